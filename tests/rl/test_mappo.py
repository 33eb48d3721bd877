"""MAPPO pieces: the KL regulariser, one update on a fixed batch, running normalisers, the trust region."""

import copy

import pytest
import torch

from dydex.policies.networks import RunningNorm
from dydex.rl.config import MAPPOConfig
from dydex.rl.mappo import Agent, AgentSpec
from dydex.rl.ppo import Batch, gaussian_kl, update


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


def test_trust_region_by_hand_worked_kls():
    from dydex.rl.ppo import adapt_rate, mean_kl

    # log r = +-0.1: KL = mean((r - 1) - log r) = (0.0051709 + 0.0048374) / 2 = 0.0050042.
    assert mean_kl(torch.exp(torch.tensor([0.1, -0.1]))) == pytest.approx(0.0050042, abs=1e-7)
    assert mean_kl(torch.ones(5)) == 0.0
    # Replicas sum (total, count) before dividing: two identical ones give the same mean.
    assert mean_kl(torch.exp(torch.tensor([0.1, -0.1])), lambda t: 2 * t) == pytest.approx(
        0.0050042, abs=1e-7
    )
    cfg = MAPPOConfig(lr=1e-4, desired_kl=0.01, actor_lr_min=1e-6)
    group = {"lr": 1e-4}
    # Within [desired / 2, 2 desired]: the step stays, the rate is kept.
    assert adapt_rate(group, cfg, 0.0050042) is True and group["lr"] == 1e-4
    # log r = +-0.3 gives 0.0453385 > 0.02: the step is undone, the rate / 1.5.
    assert adapt_rate(group, cfg, 0.0453385) is False and group["lr"] == pytest.approx(1e-4 / 1.5)
    # Under 0.005: the rate x 1.5, never above MAPPOConfig.lr ...
    assert adapt_rate(group, cfg, 0.001) is True and group["lr"] == pytest.approx(1e-4)
    assert adapt_rate(group, cfg, 0.0) is True and group["lr"] == 1e-4
    # ... and never under actor_lr_min.
    group["lr"] = 1.2e-6
    assert adapt_rate(group, cfg, 1.0) is False and group["lr"] == 1e-6
    with pytest.raises(ValueError, match=r"MAPPOConfig.actor_lr_min must be in \(0, lr\]"):
        MAPPOConfig(lr=1e-4, actor_lr_min=1e-3)


def test_trust_region_bounds_one_update_of_a_narrow_policy():
    # A warm actor (a last layer that is not near zero) at a sigma of 0.01, Adam at 1e-3: eight
    # epochs move the policy by a KL of hundreds of nats; with desired_kl 0.01 every kept step
    # stays within 0.02 of the rollout's policy, the rate falls, and the critic still learns.
    def run(desired_kl):
        torch.manual_seed(0)
        cfg = MAPPOConfig(
            hidden=(32, 32), epochs=8, minibatch_size=256, lr=1e-3, init_std=0.01, desired_kl=desired_kl
        )
        agent = Agent(AgentSpec("thrower", 6, 4, 5), cfg)
        torch.nn.init.normal_(agent.actor.net[-1].weight, std=0.3)
        start = copy.deepcopy(agent.actor)
        batch = _batch(agent)
        value_before = ((agent.critic(batch.state) - batch.returns) ** 2).mean().item()
        stats = update(agent, cfg, batch, torch.Generator().manual_seed(0))
        with torch.no_grad():
            kl = gaussian_kl(start.distribution(batch.obs), agent.actor.distribution(batch.obs)).mean()
            value_after = ((agent.critic(batch.state) - batch.returns) ** 2).mean().item()
        return kl.item(), stats, value_after < value_before, agent, start

    free, free_stats, _, _, _ = run(0.0)
    held, stats, critic_learns, agent, start = run(0.01)
    assert free > 100.0 and "actor_lr" not in free_stats
    assert held <= 0.02 and critic_learns
    assert stats["actor_steps"] < 8 and stats["actor_lr"] < 1e-3
    if stats["actor_steps"] == 0:  # the first step was undone: the actor is the rollout's exactly
        for a, b in zip(agent.actor.parameters(), start.parameters(), strict=True):
            assert torch.equal(a, b)
