"""Advantage estimation: GAE with time-outs kept apart from terminations, and the hybrid advantage.

Shapes: every input is (T, num_envs) for a rollout of T steps, time-major.

Conventions. At step t the env returned r_t and the flags terminated_t, truncated_t. The value
of the state that followed, `next_values[t] = V(s_{t+1})`, is the value of the final state of
the finished episode when step t ended one (the env's `final_state`), else of the next state.
    delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)
    A_t     = delta_t + gamma lambda (1 - done_t) A_{t+1},  done_t = terminated_t or truncated_t
A termination has no future (no bootstrap); a time-out is cut from the recursion but bootstraps
on the value of the state it was cut at (Pardo et al., "Time limits in RL", 2018).
"""

from __future__ import annotations

import torch


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates and returns (A + V). Each Shape: (T, num_envs)."""
    terminated = terminated.to(rewards.dtype)
    done = torch.maximum(terminated, truncated.to(rewards.dtype))
    delta = rewards + gamma * (1.0 - terminated) * next_values - values
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        running = delta[t] + gamma * lam * (1.0 - done[t]) * running
        advantages[t] = running
    return advantages, advantages + values


def internal_advantage(
    values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor
) -> torch.Tensor:
    """A_I(s_t, s_{t+1}) = min(V(s_{t+1}) - V(s_t), 0) (Eq. 14, after DexCatch).

    At a termination the next state's value is 0 (no future), as in the TD error; at a time-out
    it is the value of the state the episode was cut at. Shape: (T, num_envs).
    """
    next_v = (1.0 - terminated.to(values.dtype)) * next_values
    return torch.clamp(next_v - values, max=0.0)


def hybrid_advantage(
    gae_advantages: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    beta1: float,
    beta2: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """A_hybrid = A_GAE + beta1 A_I + beta2 A_N, A_N ~ N(0, 1) (Eq. 14). Shape: (T, num_envs)."""
    noise = torch.randn(gae_advantages.shape, generator=generator, dtype=gae_advantages.dtype)
    noise = noise.to(gae_advantages.device)  # drawn on the CPU generator: the same numbers on any device
    return gae_advantages + beta1 * internal_advantage(values, next_values, terminated) + beta2 * noise
