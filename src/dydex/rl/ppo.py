"""One agent's PPO step: its advantages (GAE or the hybrid advantage) and K epochs of minibatch
updates of its actor and critic (paper Eq. 11-14), with the human regulariser (Eq. 13), an anchor
to a warm start's actor, and a KL-adaptive learning rate for the actor's trust region.

`rl.mappo` runs it once per agent and iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from dydex.policies.networks import GaussianActor
from dydex.rl.advantages import gae, hybrid_advantage
from dydex.rl.config import MAPPOConfig

if TYPE_CHECKING:
    from dydex.rl.mappo import Agent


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
    human_dims: int | slice | None = None,
    train_actor: bool = True,
    anchor: GaussianActor | None = None,
    anchor_coef: float = 0.0,
    reduce=None,
) -> dict[str, float]:
    """K epochs of minibatch PPO on one agent's batch. Returns mean losses and statistics.

    Actor loss (Eq. 11, 13):  (1 - lambda_reg) L_clip - lambda_reg ... as a minimisation:
        L = (1 - lambda_reg) * -E[min(r A, clip(r, 1 - eps, 1 + eps) A)] + lambda_reg * KL(pi* || pi)
            - c_ent H(pi)
    Critic loss: max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2) on normalised returns.
    `allreduce`, if given, averages gradients across processes before each optimiser step.
    `human_dims`: the KL covers these action dims (a slice, or an int for the first ones: the
    thrower's part of the single-agent ablation's 26-dim action); None: all.
    `train_actor` False: the critic's loss alone (the actor gets no gradient and does not move).
    `anchor`, `anchor_coef`: a frozen actor (the warm start's) and the weight of KL(anchor || pi)
    added to the actor's loss, `MAPPOConfig.anchor_coef`.
    With `MAPPOConfig.desired_kl`, every actor step is measured on its minibatch (KL(pi_old || pi)
    after it) and the actor's learning rate (the optimiser's first group) adapts; a step that
    leaves the trust region is undone and the actor stops for this rollout (the critic goes on).
    `reduce`, if given, sums a tensor across processes, so that every replica measures one KL.
    """
    n = batch.obs.shape[0]
    mb = min(cfg.minibatch_size, n)
    stats: dict[str, list[float]] = {
        k: []
        for k in ("policy_loss", "value_loss", "entropy", "kl_human", "kl_anchor", "approx_kl", "clip_frac")
    }
    trust = cfg.desired_kl > 0.0 and train_actor
    actor_steps = 0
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
                k = (
                    human_dims
                    if isinstance(human_dims, slice)
                    else slice(0, human_dims or dist.loc.shape[-1])
                )
                own = torch.distributions.Normal(dist.loc[..., k], dist.scale[..., k])
                kl_human = gaussian_kl(human, own).mean()
                loss = (1.0 - lambda_reg) * loss + lambda_reg * kl_human
                stats["kl_human"].append(kl_human.item())
            if anchor is not None and anchor_coef > 0.0:
                with torch.no_grad():
                    start = anchor.distribution(batch.obs[idx])
                kl_anchor = gaussian_kl(start, dist).mean()
                loss = loss + anchor_coef * kl_anchor
                stats["kl_anchor"].append(kl_anchor.item())
            if not train_actor:  # the critic's warm-up or a stopped actor: its statistics, no gradient
                loss = torch.zeros(())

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
            if trust and train_actor:
                before = [q.detach().clone() for q in agent.actor.parameters()]
            agent.optimizer.step()
            if trust and train_actor:
                with torch.no_grad():
                    moved = agent.actor.distribution(batch.obs[idx]).log_prob(batch.actions[idx]).sum(-1)
                    kl = mean_kl(torch.exp(moved - batch.log_probs[idx]), reduce)
                train_actor = adapt_rate(agent.optimizer.param_groups[0], cfg, kl)
                if not train_actor:  # the step left the trust region: undone, and the actor stops
                    with torch.no_grad():
                        for q, b in zip(agent.actor.parameters(), before, strict=True):
                            q.copy_(b)
            actor_steps += int(train_actor)

            with torch.no_grad():
                log_ratio = log_prob - batch.log_probs[idx]
                stats["approx_kl"].append(((ratio - 1.0) - log_ratio).mean().item())
                stats["clip_frac"].append(((ratio - 1.0).abs() > cfg.clip).float().mean().item())
            stats["policy_loss"].append(policy_loss.item())
            stats["value_loss"].append(value_loss.item())
            stats["entropy"].append(entropy.item())
    out = {k: sum(v) / len(v) for k, v in stats.items() if v}
    if cfg.desired_kl > 0.0:  # logged from the first update on (the critics' warm-up too)
        out |= {"actor_lr": agent.optimizer.param_groups[0]["lr"], "actor_steps": float(actor_steps)}
    return out


def mean_kl(ratio: torch.Tensor, reduce=None) -> float:
    """KL(pi_old || pi) estimated on actions drawn from pi_old, from their probability ratios
    r = pi / pi_old: mean((r - 1) - log r) (unbiased, never negative). `reduce`, if given, sums
    (total, count) across processes first. Shape: ratio (B,)."""
    kl = torch.stack([((ratio - 1.0) - torch.log(ratio)).sum(), ratio.new_tensor(float(ratio.numel()))])
    if reduce is not None:
        kl = reduce(kl)
    return float(kl[0] / kl[1])


def adapt_rate(group: dict, cfg: MAPPOConfig, kl: float) -> bool:
    """The actor's learning rate (`group["lr"]`) after a step that moved it by `kl`, and whether
    the step stays (`MAPPOConfig.desired_kl`): above twice the target it is undone and the rate
    divided by 1.5, under half of it the rate is multiplied by 1.5, within [actor_lr_min, lr]."""
    if kl > 2.0 * cfg.desired_kl:
        group["lr"] = max(cfg.actor_lr_min, group["lr"] / 1.5)
        return False
    if kl < 0.5 * cfg.desired_kl:
        group["lr"] = min(cfg.lr, group["lr"] * 1.5)
    return True
