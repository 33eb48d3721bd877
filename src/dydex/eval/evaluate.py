"""`dydex eval`: deterministic, seeded evaluation of a trained policy pair, per object (paper §IV).

    dydex eval --checkpoint checkpoints/mappo_cpu_geometric --objects train --episodes 1000
    dydex eval --checkpoint runs/RUN --objects my_objects.yaml --episodes 100 --video

The policies act with their means (no sampling). Each object gets `envs_per_object` envs, each of
which runs the same number of whole episodes from reset, all of them counted (counting the first
episodes to finish would favour short, failed ones). Seeded: the same seed gives the same table.

Written to `--out` (by `eval.report`): `eval.md` (the paper's table, failure counts,
human-likeness), `eval.csv` (one row per object and the average), `eval.json` (everything, with
the settings), and with
`--video` MP4s of the first episode of the first `video_envs` envs (external | head camera).
Human-likeness (see `dydex.eval.metrics`) is measured per throw; with `--scripted-baseline` the
scripted human-like thrower (the catcher holding still) runs on the same objects and seeds beside
the policy, and its figures are written next to the policy's.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dydex.checkpoints import CheckpointError, candidates, load, require_keys
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import FAILURES, HandoverEnv
from dydex.eval.metrics import Outcome, episode_outcome, release_step, summarise, throw_figures, throw_window
from dydex.eval.report import markdown, to_csv
from dydex.rl.config import MAPPOConfig
from dydex.rl.mappo import Agent
from dydex.rl.ppo import gaussian_kl
from dydex.serialize import from_jsonable


def checkpoint_file(path: Path) -> Path:
    """`path` itself if it is a file, else `path/checkpoint.pt` (a run directory). A relative path
    that does not exist from the working directory is looked up in the repository the package is
    installed from, where the committed checkpoints are (see `dydex.checkpoints`)."""
    places = [p / "checkpoint.pt" if p.is_dir() else p for p in candidates(path)]
    file = next((p for p in places if p.is_file()), None)
    if file is None:
        looked = " and ".join(str(p.resolve()) for p in places)
        raise FileNotFoundError(f"checkpoint: no checkpoint file at {path} (looked for {looked})")
    if not (file.parent / "config.json").is_file():
        raise FileNotFoundError(f"checkpoint: no config.json next to {file} (the run's resolved config)")
    return file


def run_config(checkpoint: Path) -> dict:
    """The resolved training config saved next to a checkpoint."""
    return json.loads((checkpoint_file(checkpoint).parent / "config.json").read_text())


def network_sizes(checkpoint: Path) -> dict:
    """The hidden sizes a run's networks were built with (its config.json's): MAPPOConfig's
    `hidden` and, where an agent's differ (a `dydex merge` pair's), `agent_hidden`."""
    algo = run_config(checkpoint)["algo"]
    sizes = {a: tuple(h) for a, h in algo.get("agent_hidden", {}).items()}
    return {"hidden": tuple(algo["hidden"]), "agent_hidden": sizes}


def load_algorithm(checkpoint: Path, env: HandoverEnv):
    """The learner of a training checkpoint for `env`, rebuilt by the name the checkpoint records
    (older ones: their config.json's `algo.algo`) with the run's network sizes. Returns (algorithm,
    the view of `env` it acts on: `rl.algorithm.learning_env`)."""
    from dydex.rl.algorithm import learning_env, make_algorithm

    file = checkpoint_file(checkpoint)
    run_cfg = run_config(file)
    blob = load(file)
    require_keys(blob, ("agents",), file)
    name = blob.get("algorithm", run_cfg["algo"]["algo"])
    cfg = MAPPOConfig(**network_sizes(file), algo=name, lambda_reg=0.0)
    view = learning_env(name, env)
    algorithm = make_algorithm(name, view, cfg)
    if set(blob["agents"]) != set(view.possible_agents):
        raise CheckpointError(
            f"checkpoint {file} holds agents {sorted(blob['agents'])}, its config.json says {name} "
            f"(agents {sorted(view.possible_agents)})"
        )
    algorithm.load_state_dict({"agents": blob["agents"]})
    for module in algorithm.modules():
        module.eval()
    return algorithm, view


def load_agents(checkpoint: Path, env: HandoverEnv) -> tuple[dict[str, Agent], str]:
    """The actor-critic agents of an on-policy checkpoint (`load_algorithm`) and its algorithm's name."""
    algorithm, _ = load_algorithm(checkpoint, env)
    return algorithm.agents, algorithm.name


class PolicyPair:
    """The trained actors of a checkpoint, acting with their means on the task's agents."""

    name = "policy"

    def __init__(self, checkpoint: Path, env: HandoverEnv) -> None:
        algorithm, self.view = load_algorithm(checkpoint, env)
        self.algo = algorithm.name
        self.policy = algorithm.policy()
        self.thrower_agent, self.thrower_part = self.view.thrower_part

    def act(self, env: HandoverEnv, obs: dict) -> tuple[dict[str, np.ndarray], torch.distributions.Normal]:
        """Mean actions per task agent and the thrower's action distribution."""
        with torch.no_grad():
            own = {a: torch.as_tensor(o, dtype=torch.float32) for a, o in self.view.agent_obs(obs).items()}
            dists = self.policy.distributions(own)
        actions = self.view.task_actions({a: d.loc.numpy().astype(np.float64) for a, d in dists.items()})
        d, k = dists[self.thrower_agent], self.thrower_part
        return actions, torch.distributions.Normal(d.loc[..., k], d.scale[..., k])


class ScriptedPair:
    """The scripted human-like thrower with the catcher holding still (the demonstrations' source).

    Its "distribution" for the KL figure is a Gaussian at the scripted action with pi*'s sigma, so
    that KL(pi* || it) = sum_j (mu*_j - a_j)^2 / (2 sigma*_j^2): the policy figure's counterpart.
    """

    name = "scripted"

    def __init__(self, env: HandoverEnv, seed: int, human_std: torch.Tensor | None) -> None:
        from dydex.demos.scripted import ScriptedThrower

        self.thrower = ScriptedThrower(env, seed=seed)
        self.human_std = human_std

    def act(
        self, env: HandoverEnv, obs: dict
    ) -> tuple[dict[str, np.ndarray], torch.distributions.Normal | None]:
        a = self.thrower.act()
        actions = {"thrower": a, "catcher": env.hold_action()["catcher"]}
        if self.human_std is None:
            return actions, None
        loc = torch.as_tensor(a, dtype=torch.float32)
        return actions, torch.distributions.Normal(loc, self.human_std.expand_as(loc))


@dataclass
class Rollouts:
    """What `rollout` measured."""

    outcomes: list[Outcome]
    frames: dict[int, list[np.ndarray]]
    """Two-view frames of the first episode of each filmed env."""
    step_dt: float = 0.0
    """Seconds per control step: the unit of the outcomes' `steps` and `release`."""


def rollout(
    env: HandoverEnv,
    pair,
    per_env: int | np.ndarray,
    seed: int,
    human=None,
    film: list[int] | None = None,
    video_height: int = 240,
    progress: bool = False,
    keep_paths: bool = False,
) -> Rollouts:
    """Run `per_env` whole episodes in every env of `env`; measure each one.

    Args:
        per_env: episodes of each env, one number for all or Shape: (num_envs,).
        pair: `PolicyPair` or `ScriptedPair`.
        human: pi* (a `HumanPolicy`) for the KL figure, or None.
        film: envs whose first episode is filmed (two views per control step).
        keep_paths: keep each episode's object path and p_target in its `Outcome`.
    """
    from tqdm import tqdm

    from dydex.eval.video import TwoViewCamera

    n = env.num_envs
    per_env = np.broadcast_to(np.asarray(per_env, dtype=int), (n,))
    names = [o.name for o in env.objects]
    arm = env.indices["thrower"].arm_qpos
    p_obj = env.layout.state["p_obj"]
    obs = env.reset(seed=seed)
    camera = TwoViewCamera(env, film, video_height) if film else None
    frames: dict[int, list[np.ndarray]] = {i: [] for i in film or []}
    filming = set(film or [])
    # Per-step records of the running episode of every env, indexed (step in episode, env): one
    # vectorised write per step; an env's rows are read back only when its episode ends.
    T, envs = env.max_episode_length, np.arange(n)
    rec_q, rec_p = np.zeros((T, n, len(arm))), np.zeros((T + 1, n, 3))
    rec_c, rec_t = np.zeros((T, n), dtype=bool), np.zeros((T, n), dtype=bool)
    rec_kl = np.zeros((T, n))
    target = env.target.copy()
    finished = np.zeros(n, dtype=int)
    outcomes: list[Outcome] = []
    bar = tqdm(
        total=int(per_env.sum()), desc=f"episodes ({pair.name})", disable=not progress, dynamic_ncols=True
    )
    try:
        while (finished < per_env).any():
            if camera is not None:
                for i in filming:
                    frames[i].append(camera.frame(i))
            k = env.episode_length.copy()  # this step's index in each env's episode
            rec_q[k, envs] = env.gather("qpos")[:, arm]
            rec_p[k, envs] = env.object_pos
            actions, thrower_dist = pair.act(env, obs)
            measure_kl = human is not None and thrower_dist is not None
            if measure_kl:
                with torch.no_grad():
                    o_star = env.layout.human_obs(torch.as_tensor(env.state(), dtype=torch.float32))
                    rec_kl[k, envs] = gaussian_kl(human.distribution(o_star), thrower_dist).numpy()
            obs, _, _, _, info = env.step(actions)
            rec_c[k, envs] = info["contact"]["catcher"]
            rec_t[k, envs] = info["contact"]["thrower"]
            ended = np.flatnonzero(info["done"] & (finished < per_env))
            for i in ended:
                length = k[i] + 1
                rec_p[length, i] = info["final_state"][i, p_obj]
                c, t = rec_c[:length, i], rec_t[:length, i]
                failures = tuple(f for f in FAILURES if info["failure_masks"][f][i])
                outcome = episode_outcome(names[env.object_index[i]], c, t, env.max_episode_length, failures)
                if outcome.success != bool(info["success"][i]):
                    raise RuntimeError("episode_outcome disagrees with the env's success flag")
                path = rec_p[: length + 1, i].copy()
                outcome.human = throw_figures(rec_q[:length, i], path, c, t, env.step_dt)
                outcome.release = None if not c.any() and t[-1] else release_step(c, t)
                if measure_kl:
                    window = max(throw_window(c), 1)
                    outcome.human["kl_human"] = float(np.mean(rec_kl[:window, i]))
                if keep_paths:
                    outcome.path, outcome.target = path, target[i].copy()
                outcomes.append(outcome)
                finished[i] += 1
                filming.discard(i)
                bar.update(1)
            target[info["done"]] = env.target[info["done"]]  # the new episodes' p_target
    finally:
        bar.close()
        if camera is not None:
            camera.close()
    return Rollouts(outcomes, frames, env.step_dt)


@dataclass
class EvalConfig:
    """Evaluate a trained policy pair per object: the paper's table, failures, human-likeness."""

    checkpoint: Path = Path("checkpoints/mappo_cpu_geometric")
    """A run directory (its checkpoint.pt) or a checkpoint file, with the run's config.json beside it."""
    experts: bool = False
    """Evaluate the privileged expert pair (`dydex.experts`: the scripted thrower and the scripted
    catcher, reading the true state) in the default env instead of a checkpoint: the ceiling a
    learned pair is measured against. With --scripted-baseline, the still-catcher row beside it."""
    objects: str = "train"
    """"train", "unseen", "all", catalogue names (comma-separated) or a user object file (.yaml/.json)."""
    episodes: int = 1000
    """Episodes per object."""
    seed: int = 0
    """Seed of the env (targets, randomisation, noise), >= 0."""
    randomization: bool = True
    """Domain randomisation on (the paper evaluates with it). A catalogue object's mass is then drawn
    from U(0.3, 0.5) kg, the paper's range; a user object's mass is its own mass times U(0.75, 1.25),
    so the object file's mass is the centre of its randomisation (docs/objects.md)."""
    envs_per_object: int = 50
    """Parallel envs per object. Each runs whole episodes from reset, all of them counted; when
    `episodes` is not a multiple of it, the first `episodes mod envs_per_object` envs of an object
    run one episode more, so that every object gets exactly `episodes`."""
    feature_source: str = ""
    """Override the run's feature source ("geometric", "rgb", "none"); empty: the run's own."""
    human_policy: Path | None = Path("checkpoints/human/policy.pt")
    """pi* for the KL figure (skipped if the file does not exist or None)."""
    scripted_baseline: bool = False
    """Also run the scripted human-like thrower on the same objects and seed (human-likeness beside)."""
    out: Path = Path("out/eval")
    """Directory for eval.md, eval.csv, eval.json and videos/."""
    video: bool = False
    """Write MP4s (external | head camera) of the first episode of `video_envs` envs."""
    video_envs: int = 2
    """How many envs to film with --video, spread over the objects."""
    video_height: int = 240
    """Video frame height, pixels."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        for name in ("episodes", "envs_per_object", "video_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"EvalConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.video_height < 32:
            raise ValueError(f"EvalConfig.video_height must be >= 32, got {self.video_height}")
        if self.seed < 0:
            raise ValueError(f"EvalConfig.seed must be >= 0, got {self.seed}")


@dataclass
class ExpertEvalConfig(EvalConfig):
    """Evaluate the privileged expert pair per object (`dydex eval --experts`): the ceiling a
    learned pair is compared with on the same seeds."""

    experts: bool = True
    """Evaluate the expert pair (False: the checkpoint, as `dydex eval`)."""
    out: Path = Path("out/eval_experts")
    """Directory for eval.md, eval.csv, eval.json and videos/."""


def episode_budgets(episodes: int, envs_per_object: int, num_objects: int) -> np.ndarray:
    """Episodes of each eval env so that every object gets exactly `episodes`: env i (object
    i mod K, the j = i // K-th env of it) runs episodes // P, plus one if j < episodes mod P, with
    P = min(envs_per_object, episodes) envs per object. Shape: (P * K,)."""
    per_object = min(envs_per_object, episodes)
    j = np.arange(per_object * num_objects) // num_objects
    return episodes // per_object + (j < episodes % per_object)


def make_eval_env(cfg: EvalConfig) -> tuple[HandoverEnv, np.ndarray]:
    """The evaluation env (the run's env settings, `cfg`'s objects) and the episodes of each env
    (`episode_budgets`), Shape: (num_envs,)."""
    from dydex.assets.objects import resolve_objects

    names = resolve_objects(cfg.objects)
    per_object = min(cfg.envs_per_object, cfg.episodes)
    per_env = episode_budgets(cfg.episodes, cfg.envs_per_object, len(names))
    overrides = {"feature_source": cfg.feature_source} if cfg.feature_source else {}
    if cfg.experts:
        rand = RandomizationConfig(enabled=cfg.randomization)
        env_cfg = EnvConfig(
            num_envs=per_object * len(names), objects=cfg.objects, randomization=rand, **overrides
        )
        return HandoverEnv(env_cfg, seed=cfg.seed), per_env
    env_cfg = run_env_config(
        cfg.checkpoint,
        num_envs=per_object * len(names),
        objects=cfg.objects,
        randomization=cfg.randomization,
        **overrides,
    )
    return HandoverEnv(env_cfg, seed=cfg.seed), per_env


def policy_rollout(cfg: EvalConfig, **kw) -> tuple[list[str], Rollouts]:
    """`cfg`'s episodes of its checkpoint's policy pair, without writing anything: the env's object
    names and the `Rollouts` (`kw` goes to `rollout`)."""
    env, per_env = make_eval_env(cfg)
    try:
        pair = PolicyPair(checkpoint_file(cfg.checkpoint), env)
        return [o.name for o in env.objects], rollout(env, pair, per_env, cfg.seed, **kw)
    finally:
        env.close()


def run_env_config(checkpoint: Path, randomization: bool = True, **changes) -> EnvConfig:
    """The env config a run trained with (its feature source, action filter, target box, reward,
    randomisation ranges), with `changes` applied, randomisation on or off, and the training
    curriculum off (`catch_start_prob` 0: every episode is a handover)."""
    run_env = dict(run_config(checkpoint)["env"])
    if isinstance(run_env.get("action_filter"), int | float):  # older runs: one weight for both agents
        run_env["action_filter"] = (float(run_env["action_filter"]),) * 2
    # Fields this version no longer has are dropped: what still applies of the run's env is kept.
    env = from_jsonable(EnvConfig, run_env, "config.json env", strict=False)
    rand = dataclasses.replace(env.randomization, enabled=randomization)
    return dataclasses.replace(env, randomization=rand, catch_start_prob=0.0, **changes)


def evaluate(cfg: EvalConfig) -> dict:
    """Run the evaluation, write eval.md / eval.csv / eval.json (and videos); return the result."""
    file = None if cfg.experts else checkpoint_file(cfg.checkpoint)
    env, per_env = make_eval_env(cfg)
    names = [o.name for o in env.objects]
    human = None
    found = [p for p in candidates(cfg.human_policy) if p.is_file()] if cfg.human_policy is not None else []
    if found:
        from dydex.policies.human import load_human_policy

        human = load_human_policy(found[0])
    film = None
    if cfg.video:
        # Env i throws object i mod (number of objects): env k is the first of object k.
        picks = np.linspace(0, len(names) - 1, min(cfg.video_envs, len(names))).round().astype(int)
        film = [int(k) for k in dict.fromkeys(picks.tolist())]
        film += [i for i in range(env.num_envs) if i not in film][: cfg.video_envs - len(film)]
    if cfg.experts:
        from dydex.experts import ExpertPair

        pair = ExpertPair(env, seed=cfg.seed)
    else:
        pair = PolicyPair(file, env)
    policy = rollout(env, pair, per_env, cfg.seed, human, film, cfg.video_height, cfg.progress)
    result = {
        "checkpoint": "experts" if cfg.experts else str(file),
        "objects": cfg.objects,
        "episodes_per_object": cfg.episodes,
        "seed": cfg.seed,
        "randomization": cfg.randomization,
        "feature_source": env.cfg.feature_source,
        "table": summarise(policy.outcomes, names),
    }
    if cfg.scripted_baseline:
        base_env, _ = make_eval_env(dataclasses.replace(cfg, feature_source="geometric"))
        pair = ScriptedPair(base_env, cfg.seed, None if human is None else human.std.detach())
        try:
            scripted = rollout(base_env, pair, per_env, cfg.seed, human, None, progress=cfg.progress)
        finally:
            base_env.close()
        result["scripted"] = summarise(scripted.outcomes, names)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.json").write_text(json.dumps(result, indent=2))
    (out / "eval.csv").write_text(to_csv(result))
    (out / "eval.md").write_text(markdown(result) + "\n")
    if policy.frames:
        from dydex.eval.video import write_mp4

        result["videos"] = []
        for i, frames in policy.frames.items():
            path = write_mp4(frames, out / "videos" / f"{names[env.object_index[i]]}_env{i}.mp4")
            result["videos"].append(str(path))
        (out / "eval.json").write_text(json.dumps(result, indent=2))
    env.close()
    result["frames"] = policy.frames
    return result


def run(cfg: EvalConfig) -> str:
    """`dydex eval`: evaluate, print the table, say where the files went."""
    result = evaluate(cfg)
    text = markdown(result)
    where = f"\nwritten: {cfg.out}/eval.md, eval.csv, eval.json"
    if result.get("videos"):
        where += "\nvideos: " + ", ".join(result["videos"])
    return text + where
