"""`dydex experts refit`: agents of a checkpoint fit again on the labels of finished DAgger runs.

    dydex experts refit --datasets runs/pass1 runs/pass2 runs/pass3 --init-from runs/paired --out runs/refit

Every `dydex experts distill` (and `dydex distill`) run keeps its aggregated dataset, `dataset.npz`:
each observation its students visited, labelled by the teacher. This fits the actors of `agents`
in `init_from` on the union of several runs' datasets, as a round of DAgger fits (`DAgger.fit`:
minibatch MSE, `epochs` over the union, a cosine learning rate from `lr` to `lr_final`, the
samples' weights where a run recorded them), their observation normalisers kept; the other agents
stay as they are. No env is stepped and nothing is rendered, so a fit on the labels of several
rgb-mode passes costs minutes, not the passes' hour. The result is a run directory that `dydex
eval`, `pair`, `merge` and `experts distill --init-from` read.

The runs must have recorded observations of the layout the start's actors read (checked by size)
and should come from one env and thrower: their labels are then draws from one teacher on the
states of related students. Measured (docs/results.md, study 23): on the labels of three rgb-mode
catcher passes (311,040) one catcher of the passes' width was the passes' merge's level, not above it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dydex.envs.handover import AGENTS
from dydex.envs.layout import check_agents
from dydex.rl.config import check_lr_schedule
from dydex.rl.distill import DAgger

__all__ = ["RefitConfig", "refit"]


@dataclass
class RefitConfig:
    """Agents of a checkpoint fit again on the union of DAgger runs' datasets (module doc)."""

    datasets: tuple[Path, ...] = ()
    """Run directories of finished distillations (their `dataset.npz`) or the .npz files."""
    init_from: Path = Path("runs/paired")
    """The checkpoint (or run directory) whose actors start the fit, with their normalisers and
    widths; its config.json becomes the output's."""
    out: Path = Path("runs/refit")
    """Output run directory: checkpoint.pt, config.json."""
    agents: tuple[str, ...] = ("catcher",)
    """The agents fit; the others are kept as `init_from` has them."""
    hidden: tuple[int, ...] | None = None
    """None: the fit starts from `init_from`'s actors. Sizes: the agents fit start as fresh
    networks of these hidden sizes (seeded by `seed`), with `init_from`'s normalisers and sigma."""
    epochs: int = 60
    """Epochs over the union."""
    minibatch_size: int = 512
    """Samples per gradient step."""
    lr: float = 1e-3
    """Adam learning rate at the first step."""
    lr_final: float = 1e-5
    """Learning rate at the last step (cosine decay)."""
    seed: int = 0
    """Seed of the minibatch order."""
    torch_threads: int = 1
    """torch intra-op threads."""

    def __post_init__(self) -> None:
        self.datasets = tuple(Path(d) for d in self.datasets)
        if not self.datasets:
            raise ValueError("RefitConfig.datasets must name at least one run directory or dataset.npz")
        if not self.agents:
            raise ValueError(f"RefitConfig.agents must be among {AGENTS}, got {self.agents}")
        check_agents("RefitConfig.agents", self.agents)
        for name in ("epochs", "minibatch_size", "torch_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"RefitConfig.{name} must be >= 1, got {getattr(self, name)}")
        check_lr_schedule("RefitConfig", self.lr, self.lr_final)
        if self.seed < 0:
            raise ValueError(f"RefitConfig.seed must be >= 0, got {self.seed}")
        if self.hidden is not None and (not self.hidden or min(self.hidden) < 1):
            raise ValueError(f"RefitConfig.hidden must be positive sizes (or None), got {self.hidden}")


def dataset_file(path: Path) -> Path:
    """`path` itself if it is a file, else `path/dataset.npz`; FileNotFoundError if neither is."""
    file = path if path.is_file() else path / "dataset.npz"
    if not file.is_file():
        raise FileNotFoundError(f"RefitConfig.datasets: no dataset.npz at {path}")
    return file


def load_union(
    paths: tuple[Path, ...], agents: tuple[str, ...], widths: dict[str, int], actions: dict[str, int]
) -> dict[str, list]:
    """The datasets' observations, labels and weights of `agents`, concatenated in the given order,
    as `DAgger.data` holds them (one array per key). `widths` and `actions`: each agent's observation
    and action sizes; a dataset of other sizes, or without an agent's samples, is a ValueError
    naming it."""
    data: dict[str, list] = {f"{a}_{k}": [] for a in AGENTS for k in ("obs", "label", "weight")}
    for path in paths:
        file = dataset_file(path)
        with np.load(file) as blob:
            for a in agents:
                if f"{a}_obs" not in blob or f"{a}_label" not in blob:
                    raise ValueError(f"RefitConfig.datasets: {file} holds no {a} samples")
                obs = blob[f"{a}_obs"]
                if obs.ndim != 2 or obs.shape[1] != widths[a]:
                    raise ValueError(
                        f"RefitConfig.datasets: {file} has {a} observations of size {obs.shape[1:]}, "
                        f"the start's {a} reads {widths[a]}"
                    )
                label = blob[f"{a}_label"]
                if label.shape != (len(obs), actions[a]):
                    raise ValueError(
                        f"RefitConfig.datasets: {file} has {a} labels of shape {label.shape}, "
                        f"expected ({len(obs)}, {actions[a]}) (the start's {a} actions)"
                    )
                weight = blob[f"{a}_weight"] if f"{a}_weight" in blob else np.ones(len(obs), np.float32)
                data[f"{a}_obs"].append(obs.astype(np.float32))
                data[f"{a}_label"].append(label.astype(np.float32))
                data[f"{a}_weight"].append(weight.astype(np.float32))
    return {k: [np.concatenate(v)] if v else [] for k, v in data.items()}


class Refitter(DAgger):
    """The fit of one DAgger round on a given union of datasets, without an env."""

    def __init__(self, cfg: RefitConfig) -> None:
        from dydex.checkpoints import load
        from dydex.eval.evaluate import checkpoint_file, network_sizes, run_config
        from dydex.rl.config import MAPPOConfig
        from dydex.rl.mappo import Agent, AgentSpec

        torch.set_num_threads(cfg.torch_threads)
        self._setup(cfg)
        torch.manual_seed(cfg.seed)
        file = checkpoint_file(Path(cfg.init_from))
        self.config = copy.deepcopy(run_config(file))
        self.config["profile"] = "refit on DAgger datasets"
        self.config["refit"] = {"datasets": [str(d) for d in cfg.datasets], "init_from": str(file)}
        blob = load(file, "RefitConfig.init_from")
        sizes = network_sizes(file)
        algo = MAPPOConfig(**sizes, lambda_reg=0.0)
        fresh = {}
        if cfg.hidden is not None:
            agent_hidden = sizes["agent_hidden"] | dict.fromkeys(cfg.agents, tuple(cfg.hidden))
            fresh = dict.fromkeys(
                cfg.agents, MAPPOConfig(hidden=sizes["hidden"], agent_hidden=agent_hidden, lambda_reg=0.0)
            )
            self.config["algo"]["agent_hidden"] = {a: list(h) for a, h in agent_hidden.items()}
        self.student = {}
        for a in AGENTS:
            state = blob["agents"][a]
            spec = AgentSpec(
                a,
                state["actor.obs_norm.mean"].shape[0],
                state["actor.log_std"].shape[0],
                state["critic.state_norm.mean"].shape[0],
            )
            self.student[a] = Agent(spec, fresh.get(a, algo))
            if a in fresh:  # a fresh network that reads and acts as the start's: its normaliser, its sigma
                keep = ("actor.obs_norm.", "actor.log_std", "critic.state_norm.", "critic.value_norm.")
                own = self.student[a].state_dict()
                own |= {k: v for k, v in state.items() if k.startswith(keep)}
                self.student[a].load_state_dict(own)
            else:
                self.student[a].load_state_dict(state)
        self.keep_norm = True  # the actors read the observations as their normalisers do
        self.optimizers = {
            a: torch.optim.Adam(self.student[a].actor.net.parameters(), lr=cfg.lr) for a in cfg.agents
        }
        widths = {a: self.student[a].spec.obs_dim for a in cfg.agents}
        actions = {a: self.student[a].spec.act_dim for a in cfg.agents}
        self.data = load_union(cfg.datasets, tuple(cfg.agents), widths, actions)

    def run(self) -> Path:
        from dydex.policies.ensemble import write_run

        losses = self.fit()
        algo = self.config["algo"]
        widths = {a: algo.get("agent_hidden", {}).get(a, algo["hidden"]) for a in AGENTS}
        agents = {a: self.student[a].state_dict() for a in AGENTS}
        self.config["refit"] |= {"samples": len(self.data[f"{self.cfg.agents[0]}_obs"][0])} | losses
        # The fit agents are no longer the members of a merge the start may have been: no merge record.
        write_run(self.out, agents, self.config, widths, algo["hidden"], self.config["profile"])
        return self.out


def refit(cfg: RefitConfig) -> Path:
    """Fit `cfg.agents` of `cfg.init_from` on the union of `cfg.datasets`; return the run directory."""
    out = Refitter(cfg).run()
    print(f"refit: {out} (checkpoint.pt, config.json)")
    return out
