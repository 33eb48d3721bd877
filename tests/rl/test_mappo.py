"""MAPPO pieces: the KL regulariser, one update on a fixed batch, running normalisers."""

import pytest
import torch

from dydex.policies.networks import RunningNorm
from dydex.rl.config import MAPPOConfig
from dydex.rl.mappo import Agent, AgentSpec, Batch, gaussian_kl, update


def test_gaussian_kl_matches_torch():
    torch.manual_seed(0)
    p = torch.distributions.Normal(torch.randn(7, 13), torch.rand(7, 13) + 0.1)
    q = torch.distributions.Normal(torch.randn(7, 13), torch.rand(7, 13) + 0.1)
    expected = torch.distributions.kl_divergence(p, q).sum(-1)
    torch.testing.assert_close(gaussian_kl(p, q), expected)
    # Eq. 12 written out for one dimension.
    mp, sp, mq, sq = 0.3, 0.5, -0.2, 0.8
    by_hand = torch.log(torch.tensor(sq / sp)) + (sp**2 + (mp - mq) ** 2) / (2 * sq**2) - 0.5
    one = gaussian_kl(
        torch.distributions.Normal(torch.tensor([[mp]]), torch.tensor([[sp]])),
        torch.distributions.Normal(torch.tensor([[mq]]), torch.tensor([[sq]])),
    )
    torch.testing.assert_close(one[0], by_hand)


def _batch(agent, n=256, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, agent.spec.obs_dim, generator=g)
    state = torch.randn(n, agent.spec.state_dim, generator=g)
    with torch.no_grad():
        dist = agent.actor.distribution(obs)
        actions = dist.sample()
        log_probs = dist.log_prob(actions).sum(-1)
        values = agent.critic(state)
    # Advantages favour actions with a positive first component: the policy should move toward it.
    advantages = torch.sign(actions[:, 0])
    returns = torch.randn(n, generator=g)
    return Batch(
        obs, state, actions, log_probs, values, returns, advantages, human_obs=torch.randn(n, 19, generator=g)
    )


class _Human:
    def distribution(self, o_star):
        return torch.distributions.Normal(
            torch.full((o_star.shape[0], 4), 0.7), torch.full((o_star.shape[0], 4), 0.2)
        )


def test_update_on_a_fixed_batch_lowers_the_losses():
    torch.manual_seed(0)
    cfg = MAPPOConfig(hidden=(32, 32), epochs=20, minibatch_size=256, lr=1e-3)
    agent = Agent(AgentSpec("thrower", 6, 4, 5), cfg)
    batch = _batch(agent)
    mean_before = agent.actor(batch.obs)[:, 0].mean().item()
    value_before = ((agent.critic(batch.state) - batch.returns) ** 2).mean().item()
    stats = update(agent, cfg, batch, torch.Generator().manual_seed(0))
    value_after = ((agent.critic(batch.state) - batch.returns) ** 2).mean().item()
    assert value_after < value_before
    assert agent.actor(batch.obs)[:, 0].mean().item() > mean_before + 0.05
    assert {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac"} <= set(stats)


def test_human_regularisation_pulls_toward_the_human_policy():
    torch.manual_seed(0)
    cfg = MAPPOConfig(hidden=(32, 32), epochs=30, minibatch_size=256, lr=3e-3)
    agent = Agent(AgentSpec("thrower", 6, 4, 5), cfg)
    batch = _batch(agent)
    batch.advantages = torch.zeros_like(batch.advantages)
    with torch.no_grad():
        kl_before = gaussian_kl(
            _Human().distribution(batch.human_obs), agent.actor.distribution(batch.obs)
        ).mean()
    stats = update(agent, cfg, batch, torch.Generator().manual_seed(0), human_policy=_Human(), lambda_reg=1.0)
    with torch.no_grad():
        kl_after = gaussian_kl(
            _Human().distribution(batch.human_obs), agent.actor.distribution(batch.obs)
        ).mean()
    assert kl_after < 0.5 * kl_before
    assert "kl_human" in stats


def test_running_norm_matches_batch_statistics():
    x = torch.randn(1000, 3, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1]) + 2.0
    norm = RunningNorm(3)
    for chunk in x.split(100):
        norm.update(chunk)
    torch.testing.assert_close(norm.mean, x.mean(0), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(norm.var, x.var(0, unbiased=False), rtol=1e-6, atol=1e-6)
    y = norm(x)
    torch.testing.assert_close(y.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-6, rtol=0)


def test_anchor_pulls_the_actor_back_toward_its_start():
    torch.manual_seed(0)
    cfg = MAPPOConfig(hidden=(32, 32), epochs=30, minibatch_size=256, lr=3e-3)
    start = Agent(AgentSpec("catcher", 6, 4, 5), cfg)
    agent = Agent(AgentSpec("catcher", 6, 4, 5), cfg)  # another initialisation: far from the start
    with torch.no_grad():
        agent.actor.net[-1].bias.fill_(0.3)
    batch = _batch(agent)
    batch.advantages = torch.zeros_like(batch.advantages)
    kl = lambda: gaussian_kl(start.actor.distribution(batch.obs), agent.actor.distribution(batch.obs)).mean()  # noqa: E731
    with torch.no_grad():
        before = kl()
    # Equal sigmas, every mean off by 0.3 in 4 dims: KL = 4 * 0.3^2 / (2 sigma^2) at the first step.
    sigma = cfg.init_std
    assert before.item() == pytest.approx(4 * 0.09 / (2 * sigma**2), rel=0.05)
    stats = update(agent, cfg, batch, torch.Generator().manual_seed(0), anchor=start.actor, anchor_coef=1.0)
    with torch.no_grad():
        assert kl() < 0.5 * before
    assert stats["kl_anchor"] > 0.0
    idle = update(agent, cfg, batch, torch.Generator().manual_seed(0), anchor=start.actor, anchor_coef=0.0)
    assert "kl_anchor" not in idle
