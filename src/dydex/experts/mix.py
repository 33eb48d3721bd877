"""`dydex experts mix`: a checkpoint's students and the privileged experts, agent by agent.

    dydex experts mix --checkpoint checkpoints/mappo_cpu_geometric --thrower student --catcher expert

Which agent loses the pair's handovers, and to what: each agent acts as its student (the
checkpoint's actor, its mean action) or as its privileged expert (`ExpertPair`, which reads the
true state); `expert_actions` hands one part of a student's action to its expert ("catcher.arm":
the expert's arm with the student's hand; `expert_phase` "intercept": only from the throw to the
first contact); `off` fixes randomisation terms at their nominal values
("obs_noise", or a `RandomizationConfig` switch such as "joint_damping"); `noise_parts` puts the
observation noise on some parts only. The env is the checkpoint's (`eval.evaluate.run_env_config`).
Writes `out` (JSON) if given; the command prints one line.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dydex.envs.config import RandomizationConfig
from dydex.envs.handover import AGENTS, HandoverEnv
from dydex.envs.layout import check_agents, layout_for
from dydex.envs.privileged import PrivilegedState
from dydex.eval.evaluate import PolicyPair, run_env_config
from dydex.experts.catcher import ScriptedCatcherConfig
from dydex.experts.pair import ExpertPair
from dydex.serialize import to_jsonable

ROLES = ("student", "expert")
PHASES = ("all", "intercept", "brake", "hold")
BRAKE_WINDOW = 0.2
"""Seconds from the privileged catcher's first contact that `MixConfig.expert_phase` "brake" spans."""


@dataclass
class MixConfig:
    """Students and experts mixed per agent (module doc)."""

    checkpoint: Path = Path("checkpoints/mappo_cpu_geometric")
    """A training checkpoint (`checkpoint.pt` or its run directory) whose actors are the students."""
    thrower: str = "student"
    """"student" or "expert"."""
    catcher: str = "student"
    """"student" or "expert"."""
    thrower_checkpoint: Path | None = None
    """Another checkpoint whose thrower is the thrower's student (its env must be `checkpoint`'s):
    a thrower and a catcher distilled apart, paired. None: `checkpoint`'s thrower."""
    ensemble: tuple[Path, ...] = ()
    """Further checkpoints (their env must be `checkpoint`'s): each student's action is the mean of
    its actor's and theirs (an ensemble of students trained apart, e.g. on other seeds)."""
    expert_actions: tuple[str, ...] = ()
    """Parts of a student's action its expert gives instead ("agent.arm", "agent.hand")."""
    expert_phase: str = "all"
    """Where `expert_actions` hands the catcher's parts to its expert: every step ("all") or one
    phase of the privileged catcher's catch only: "intercept" (from the throw to its first
    contact), "brake" (the `BRAKE_WINDOW` after it) or "hold" (the rest of the episode)."""
    episodes: int = 216
    """Episodes (finished in order per env; rounded up to whole rounds of `num_envs`)."""
    num_envs: int = 36
    """Parallel envs (spread over the objects)."""
    objects: str = "train"
    """Objects of the env."""
    seed: int = 11
    """Seed of the env and the experts."""
    randomization: bool = True
    """Domain randomisation on."""
    off: tuple[str, ...] = ()
    """Randomisation terms fixed at nominal: "obs_noise" or a RandomizationConfig switch."""
    noise_parts: tuple[str, ...] = ()
    """RandomizationConfig.obs_noise_parts: the observation parts that get the noise (empty: all)."""
    feature_noise: str | None = None
    """RandomizationConfig.feature_noise ("step", "frame"); None: the checkpoint's."""
    action_filter: tuple[float, float] | None = None
    """EnvConfig.action_filter (thrower, catcher); None: the checkpoint's."""
    invert_filter: tuple[str, ...] = ()
    """Agents whose expert acts through the env's arm filter (`experts.pair.through_filter`): it
    moves as without the filter."""
    action_noise: float | None = None
    """RandomizationConfig.action_noise_std, the Gaussian noise on every normalised action (the
    students' and the experts'; 0.02 is MAPPO's exploration at sigma 0.02); None: the checkpoint's."""
    out: Path | None = None
    """Where to write the result (JSON); None: print only."""

    def __post_init__(self) -> None:
        for name in AGENTS:
            if getattr(self, name) not in ROLES:
                raise ValueError(f"MixConfig.{name} must be one of {ROLES}, got {getattr(self, name)!r}")
        check_agents("MixConfig.invert_filter", self.invert_filter)
        for part in self.expert_actions:
            agent, _, piece = part.partition(".")
            if agent not in AGENTS or piece not in ("arm", "hand"):
                raise ValueError(f"MixConfig.expert_actions: 'agent.arm' or 'agent.hand', got {part!r}")
        if self.expert_phase not in PHASES:
            raise ValueError(f"MixConfig.expert_phase must be one of {PHASES}, got {self.expert_phase!r}")
        RandomizationConfig().without(self.off, "MixConfig.off")
        if self.action_noise is not None and not 0.0 <= self.action_noise <= 1.0:
            raise ValueError(f"MixConfig.action_noise must be in [0, 1], got {self.action_noise}")
        for name in ("episodes", "num_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"MixConfig.{name} must be >= 1, got {getattr(self, name)}")

    def env_config(self):
        cfg = run_env_config(
            Path(self.checkpoint),
            randomization=self.randomization,
            num_envs=self.num_envs,
            objects=self.objects,
        )
        changes = {}
        if self.feature_noise is not None:
            changes["feature_noise"] = self.feature_noise
        if self.action_noise is not None:
            changes["action_noise_std"] = self.action_noise
        rand = cfg.randomization.without(self.off, "MixConfig.off")
        rand = dataclasses.replace(rand, obs_noise_parts=tuple(self.noise_parts), **changes)
        env = {} if self.action_filter is None else {"action_filter": tuple(self.action_filter)}
        return dataclasses.replace(cfg, randomization=rand, **env)


def _pair(checkpoint: Path, env: HandoverEnv, agents: tuple[str, ...]) -> PolicyPair:
    """The students of another checkpoint, once their observations are checked to be the env's."""
    theirs = layout_for(run_env_config(Path(checkpoint))).obs
    for a in agents:
        if theirs[a].spans() != env.layout.obs[a].spans():
            raise ValueError(
                f"MixConfig: the {a} of {checkpoint} observes {theirs[a].names}, the env of the "
                f"checkpoint gives {env.layout.obs[a].names}"
            )
    return PolicyPair(Path(checkpoint), env)


def run_mix(
    cfg: MixConfig,
    catcher: ScriptedCatcherConfig | None = None,
    before_reset: Callable[[HandoverEnv, np.ndarray], None] | None = None,
) -> dict:
    """Roll the mixed pair out; returns (and writes) success, hit and failure counts.

    `catcher`: the privileged catcher's settings (None: its defaults). `before_reset(env, ids)`:
    called with the envs that finished, before their reset (`BatchedMARLEnv.before_reset`), e.g.
    to read the contacts that ended the episodes."""
    env = HandoverEnv(cfg.env_config(), seed=cfg.seed)
    if before_reset is not None:
        env.before_reset = lambda ids: before_reset(env, ids)
    students = PolicyPair(Path(cfg.checkpoint), env)
    throwers = None if cfg.thrower_checkpoint is None else _pair(cfg.thrower_checkpoint, env, ("thrower",))
    members = [_pair(c, env, AGENTS) for c in cfg.ensemble]
    # The experts act (and keep their episode state) only where one of their actions is used.
    use_experts = "expert" in (cfg.thrower, cfg.catcher) or bool(cfg.expert_actions)
    experts = None
    if use_experts:
        experts = ExpertPair(env, seed=cfg.seed, catcher=catcher, invert_filter=cfg.invert_filter)
    obs = env.reset(seed=cfg.seed)
    per_env = -(-cfg.episodes // cfg.num_envs)
    finished = np.zeros(env.num_envs, dtype=int)
    success = hit = episodes = 0
    failures: dict[str, int] = {}
    while (finished < per_env).any():
        if experts is not None:
            state = PrivilegedState.from_env(env)
            expert = {"thrower": experts.thrower.act(state), "catcher": experts.catcher.act(state)}
            expert = {a: experts.command(a, v) for a, v in expert.items()}
        actions, _ = students.act(env, obs)
        if throwers is not None:
            actions["thrower"] = throwers.act(env, obs)[0]["thrower"]
        if members:
            acted = [m.act(env, obs)[0] for m in members]
            actions = {a: np.mean([actions[a]] + [m[a] for m in acted], axis=0) for a in AGENTS}
        for a in AGENTS:
            if getattr(cfg, a) == "expert":
                actions[a] = expert[a]
        for part in cfg.expert_actions:
            agent, _, piece = part.partition(".")
            sl = env.layout.action[agent][piece]
            rows = _in_phase(experts, state, cfg.expert_phase) if agent == "catcher" else slice(None)
            actions[agent][rows, sl] = expert[agent][rows, sl]
        obs, _, _, _, info = env.step(actions)
        counted = info["done"] & (finished < per_env)
        episodes += int(counted.sum())
        success += int((info["success"] & counted).sum())
        hit += int((info["hit"] & counted).sum())
        for k, m in info["failure_masks"].items():
            failures[k] = failures.get(k, 0) + int((m & counted).sum())
        finished += info["done"]
    env.close()
    result = {
        "config": to_jsonable(cfg),
        "episodes": episodes,
        "success": success / episodes,
        "hit": hit / episodes,
        "failures": failures,
    }
    if cfg.out is not None:
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.out).write_text(json.dumps(result, indent=2) + "\n")
    return result


def _in_phase(experts: ExpertPair, state: PrivilegedState, phase: str) -> np.ndarray | slice:
    """The envs in which the privileged catcher is in `phase` (`MixConfig.expert_phase`)."""
    if phase == "all":
        return slice(None)
    return experts.catcher.in_phase(state.episode_step, phase, BRAKE_WINDOW)


def mix(cfg: MixConfig) -> str:
    """The command: `run_mix`, summed up in one line."""
    r = run_mix(cfg)
    failures = ", ".join(f"{k} {v}" for k, v in r["failures"].items() if v)
    return (
        f"thrower {cfg.thrower}, catcher {cfg.catcher} ({cfg.checkpoint}; seed {cfg.seed}, {cfg.objects}): "
        f"success {100 * r['success']:.1f} % of {r['episodes']}, hit {100 * r['hit']:.1f} %; "
        f"{failures or 'no failures'}"
    )
