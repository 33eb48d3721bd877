"""Human-regularised MAPPO (paper Algorithm 1, Eq. 11-14) with per-agent actors and critics.

CTDE: each agent's actor sees its own observation, each agent's critic the global state. The
update follows the details that decide MAPPO's results (Yu et al. 2022): value normalisation
(critics regress normalised returns), advantage normalisation per minibatch, clipped value loss,
gradient-norm clipping, several epochs of shuffled minibatches over one rollout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dydex.policies.networks import Critic, GaussianActor
from dydex.rl.advantages import gae, hybrid_advantage
from dydex.rl.config import MAPPOConfig


@dataclass(frozen=True)
class AgentSpec:
    """Dimensions of one learning agent."""

    name: str
    obs_dim: int
    act_dim: int
    state_dim: int


class Agent(nn.Module):
    """One agent's actor, critic and optimiser."""

    def __init__(self, spec: AgentSpec, cfg: MAPPOConfig) -> None:
        super().__init__()
        self.spec = spec
        self.actor = GaussianActor(spec.obs_dim, spec.act_dim, cfg.hidden, cfg.init_std)
        self.critic = Critic(spec.state_dim, cfg.hidden)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=cfg.lr)


@dataclass
class Batch:
    """One agent's rollout, flattened over (T, num_envs). Shapes in the field comments."""

    obs: torch.Tensor  # (B, obs_dim)
    state: torch.Tensor  # (B, state_dim)
    actions: torch.Tensor  # (B, act_dim)
    log_probs: torch.Tensor  # (B,)
    values: torch.Tensor  # (B,) normalised, as the critic predicted them
    returns: torch.Tensor  # (B,) normalised
    advantages: torch.Tensor  # (B,)
    human_obs: torch.Tensor | None = None  # (B, 19) o* = (q_throw, p_target, p_obj), thrower only


def gaussian_kl(p: torch.distributions.Normal, q: torch.distributions.Normal) -> torch.Tensor:
    """KL(p || q) of diagonal Gaussians, summed over action dims (Eq. 12):
    log(sigma_q / sigma_p) + (sigma_p^2 + (mu_p - mu_q)^2) / (2 sigma_q^2) - 1/2. Shape: (batch,)."""
    var_p, var_q = p.scale**2, q.scale**2
    kl = torch.log(q.scale / p.scale) + (var_p + (p.loc - q.loc) ** 2) / (2.0 * var_q) - 0.5
    return kl.sum(-1)


def compute_advantages(
    agent: Agent,
    cfg: MAPPOConfig,
    states: torch.Tensor,
    next_states: torch.Tensor,
    rewards: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    generator: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Values, advantages and returns of one agent's rollout, each Shape: (T, num_envs).

    Values and returns are in return units here; `update` normalises returns with the critic's
    value normaliser (which it updates first, MAPPO's ValueNorm).
    """
    with torch.no_grad():
        values = agent.critic.value(states)
        next_values = agent.critic.value(next_states)
    advantages, returns = gae(rewards, values, next_values, terminated, truncated, cfg.gamma, cfg.lam)
    if cfg.hybrid_advantage:
        advantages = hybrid_advantage(
            advantages, values, next_values, terminated, cfg.beta1, cfg.beta2, generator
        )
    return values, advantages, returns


def update(
    agent: Agent,
    cfg: MAPPOConfig,
    batch: Batch,
    generator: torch.Generator,
    human_policy=None,
    lambda_reg: float = 0.0,
    allreduce=None,
    human_dims: int | None = None,
) -> dict[str, float]:
    """K epochs of minibatch PPO on one agent's batch. Returns mean losses and statistics.

    Actor loss (Eq. 11, 13):  (1 - lambda_reg) L_clip - lambda_reg ... as a minimisation:
        L = (1 - lambda_reg) * -E[min(r A, clip(r, 1 - eps, 1 + eps) A)] + lambda_reg * KL(pi* || pi)
            - c_ent H(pi)
    Critic loss: max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2) on normalised returns.
    `allreduce`, if given, averages gradients across processes before each optimiser step.
    `human_dims`: the KL covers the first `human_dims` action dims (the thrower's part of the
    single-agent ablation's 26-dim action); None: all.
    """
    n = batch.obs.shape[0]
    mb = min(cfg.minibatch_size, n)
    stats: dict[str, list[float]] = {
        k: [] for k in ("policy_loss", "value_loss", "entropy", "kl_human", "approx_kl", "clip_frac")
    }
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=generator)
        for start in range(0, n - mb + 1, mb):
            idx = perm[start : start + mb]
            dist = agent.actor.distribution(batch.obs[idx])
            log_prob = dist.log_prob(batch.actions[idx]).sum(-1)
            ratio = torch.exp(log_prob - batch.log_probs[idx])
            adv = batch.advantages[idx]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            surrogate = torch.min(ratio * adv, torch.clamp(ratio, 1.0 - cfg.clip, 1.0 + cfg.clip) * adv)
            policy_loss = -surrogate.mean()
            entropy = dist.entropy().sum(-1).mean()
            loss = policy_loss - cfg.entropy_coef * entropy
            if human_policy is not None and lambda_reg > 0.0:
                with torch.no_grad():
                    human = human_policy.distribution(batch.human_obs[idx])
                k = human_dims or dist.loc.shape[-1]
                own = torch.distributions.Normal(dist.loc[..., :k], dist.scale[..., :k])
                kl_human = gaussian_kl(human, own).mean()
                loss = (1.0 - lambda_reg) * loss + lambda_reg * kl_human
                stats["kl_human"].append(kl_human.item())

            value = agent.critic(batch.state[idx])
            old = batch.values[idx]
            ret = batch.returns[idx]
            clipped = old + torch.clamp(value - old, -cfg.clip, cfg.clip)
            value_loss = torch.max((value - ret) ** 2, (clipped - ret) ** 2).mean()
            loss = loss + cfg.value_coef * value_loss

            agent.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if allreduce is not None:
                allreduce(agent.parameters())
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            agent.optimizer.step()

            with torch.no_grad():
                log_ratio = log_prob - batch.log_probs[idx]
                stats["approx_kl"].append(((ratio - 1.0) - log_ratio).mean().item())
                stats["clip_frac"].append(((ratio - 1.0).abs() > cfg.clip).float().mean().item())
            stats["policy_loss"].append(policy_loss.item())
            stats["value_loss"].append(value_loss.item())
            stats["entropy"].append(entropy.item())
    return {k: sum(v) / len(v) for k, v in stats.items() if v}
