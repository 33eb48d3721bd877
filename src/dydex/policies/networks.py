"""Actor and critic networks (paper Table "Hyperparameters": 3 hidden layers of 512, ELU).

Observations are normalised inside the networks by running statistics (`RunningNorm`), so a
checkpoint holds everything needed to act from raw env observations.
"""

from __future__ import annotations

import torch
from torch import nn


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str = "elu") -> nn.Sequential:
    """Fully connected network: in -> hidden... -> out, `activation` between layers."""
    acts = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh}
    if activation not in acts:
        raise ValueError(f"activation must be one of {tuple(acts)}, got {activation!r}")
    layers: list[nn.Module] = []
    dims = (in_dim, *hidden)
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(a, b), acts[activation]()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean / variance of inputs (Chan et al. parallel update); x -> (x - mu) / sigma, clipped.

    Shape: (..., dim). Statistics update only in `update`, never in `forward`.
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))
        self.clip = clip
        self.eps = eps

    @torch.no_grad()
    def update(self, x: torch.Tensor, reduce=None) -> None:
        """Fold a batch into the statistics. `reduce`, if given, sums tensors across processes, so
        that every process folds in the same global batch moments."""
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        n = torch.tensor(float(x.shape[0]), dtype=torch.float64)
        s1, s2 = x.sum(0), (x * x).sum(0)
        if reduce is not None:
            n, s1, s2 = reduce(n), reduce(s1), reduce(s2)
        batch_mean = s1 / n
        batch_var = torch.clamp(s2 / n - batch_mean**2, min=0.0)
        self.update_from_moments(batch_mean, batch_var, n)

    @torch.no_grad()
    def update_from_moments(self, batch_mean: torch.Tensor, batch_var: torch.Tensor, n) -> None:
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        std = torch.sqrt(self.var + self.eps).to(x.dtype)
        return torch.clamp((x - self.mean.to(x.dtype)) / std, -self.clip, self.clip)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        return y * torch.sqrt(self.var + self.eps).to(y.dtype) + self.mean.to(y.dtype)


class GaussianActor(nn.Module):
    """pi(a | o) = N(mu(o), diag(sigma^2)), sigma a learned state-independent parameter.

    Shapes: obs (batch, obs_dim) -> mean (batch, act_dim); std (act_dim,).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], init_std: float = 0.5) -> None:
        super().__init__()
        self.obs_norm = RunningNorm(obs_dim)
        self.net = mlp(obs_dim, hidden, act_dim)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(torch.log(torch.tensor(init_std)))))
        # Small last layer: the initial policy is near its mean of zero (arms still, hands mid-range).
        nn.init.orthogonal_(self.net[-1].weight, gain=0.01)
        nn.init.zeros_(self.net[-1].bias)

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.net(self.obs_norm(obs))
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action (the mean)."""
        return self.net(self.obs_norm(obs))


class Critic(nn.Module):
    """V(s) on the global state. Returns normalised values; `value_norm` maps them to returns.

    Shape: state (batch, state_dim) -> (batch,).
    """

    def __init__(self, state_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.state_norm = RunningNorm(state_dim)
        self.value_norm = RunningNorm(1, clip=float("inf"))
        self.net = mlp(state_dim, hidden, 1)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Normalised value."""
        return self.net(self.state_norm(state)).squeeze(-1)

    def value(self, state: torch.Tensor) -> torch.Tensor:
        """Value in return units."""
        return self.value_norm.denormalize(self(state).unsqueeze(-1)).squeeze(-1)


def block_diagonal(actors: list[dict[str, torch.Tensor]], prefix: str = "") -> dict[str, torch.Tensor]:
    """One `GaussianActor` state that acts as `actors` side by side.

    Given the state dicts of actors with the same depth (their entries under `prefix`, which the
    result keeps: "actor." for `rl.mappo` agents), returns the state of one actor whose input is
    their observations concatenated, whose every layer holds theirs on its diagonal (the
    off-diagonal blocks zero, so no unit reads another actor's) and whose output is their actions
    concatenated: its mean action equals theirs exactly. Widths add up: actors of (256, 256, 128)
    twice make (512, 512, 256). The normaliser is theirs concatenated (its count the smallest).
    """
    actors = [{k: v for k, v in a.items() if k.startswith(prefix)} for a in actors]
    keys = list(actors[0])
    if any(list(a) != keys for a in actors):
        raise ValueError("block_diagonal: the actors must have the same layers")
    out = {}
    for key in keys:
        parts = [a[key] for a in actors]
        if key.endswith(".weight"):
            out[key] = torch.block_diag(*parts)
        elif key.endswith("count"):
            out[key] = torch.stack(parts).min()
        else:
            out[key] = torch.cat(parts)
    return out
