"""Deterministic evaluation of a trained policy pair: per-object hit and success rates.

    python -m dydex.eval.evaluate runs/RUN/checkpoint.pt --objects train --episodes 100

The policies act with their means (no sampling). Each object gets `envs_per_object` envs, each of
which runs the same number of whole episodes from reset, all of them counted (counting the first
episodes to finish would favour short, failed ones). Seeded: the same seed gives the same table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from dydex.envs.adapters import joint_observation, split_action
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import AGENTS, FAILURES, HandoverEnv
from dydex.rl.config import MAPPOConfig
from dydex.rl.mappo import Agent, AgentSpec


def load_agents(checkpoint: Path, env: HandoverEnv) -> tuple[dict[str, Agent], str]:
    """Actors of a training checkpoint, sized from the run's config.json next to it."""
    run_cfg = json.loads((Path(checkpoint).parent / "config.json").read_text())
    algo = MAPPOConfig(hidden=tuple(run_cfg["algo"]["hidden"]), algo=run_cfg["algo"]["algo"])
    saved = torch.load(checkpoint, weights_only=False)["agents"]
    state_dim = env.state_space.shape[0]
    if algo.algo == "mappo":
        specs = [AgentSpec(a, env.observation_spaces[a].shape[0], 13, state_dim) for a in AGENTS]
    else:
        specs = [AgentSpec("agent", sum(env.observation_spaces[a].shape[0] for a in AGENTS), 26, state_dim)]
    agents = {}
    for spec in specs:
        agent = Agent(spec, algo)
        agent.load_state_dict(saved[spec.name])
        agents[spec.name] = agent.eval()
    return agents, algo.algo


def evaluate(
    checkpoint: Path,
    objects: str = "train",
    episodes: int = 100,
    seed: int = 0,
    randomization: bool = True,
    envs_per_object: int = 50,
) -> dict:
    """Per-object hit rate, success rate and failure counts over `episodes` episodes each."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    probe = EnvConfig(num_envs=1, objects=objects)
    from dydex.assets.objects import resolve_objects

    names = [o.name for o in resolve_objects(objects)]
    envs_per_object = min(envs_per_object, episodes)
    per_env = -(-episodes // envs_per_object)
    episodes = per_env * envs_per_object
    cfg = dataclasses.replace(
        probe,
        num_envs=envs_per_object * len(names),
        randomization=RandomizationConfig(enabled=randomization),
    )
    env = HandoverEnv(cfg, seed=seed)
    agents, algo = load_agents(checkpoint, env)
    obs = env.reset(seed=seed)
    done_count = np.zeros(len(names), dtype=int)
    env_done = np.zeros(env.num_envs, dtype=int)
    hits = np.zeros(len(names), dtype=int)
    successes = np.zeros(len(names), dtype=int)
    failures = {k: np.zeros(len(names), dtype=int) for k in FAILURES}
    while (done_count < episodes).any():
        with torch.no_grad():
            if algo == "mappo":
                actions = {
                    a: agents[a].actor(torch.as_tensor(obs[a], dtype=torch.float32)).numpy() for a in AGENTS
                }
            else:
                joint = (
                    agents["agent"]
                    .actor(torch.as_tensor(joint_observation(obs), dtype=torch.float32))
                    .numpy()
                )
                actions = split_action(joint)
        obs, _, _, _, info = env.step({a: v.astype(np.float64) for a, v in actions.items()})
        for i in np.flatnonzero(info["done"]):
            k = env.object_index[i]
            if env_done[i] >= per_env:
                continue
            env_done[i] += 1
            done_count[k] += 1
            hits[k] += bool(info["hit"][i])
            successes[k] += bool(info["success"][i])
            for reason, mask in info["failure_masks"].items():
                failures[reason][k] += bool(mask[i])
    table = {
        name: {
            "hit_rate": hits[k] / episodes,
            "success_rate": successes[k] / episodes,
            "failures": {r: int(failures[r][k]) for r in FAILURES},
        }
        for k, name in enumerate(names)
    }
    table["average"] = {
        "hit_rate": float(np.mean(hits / episodes)),
        "success_rate": float(np.mean(successes / episodes)),
    }
    return {
        "checkpoint": str(checkpoint),
        "episodes_per_object": episodes,
        "seed": seed,
        "randomization": randomization,
        "table": table,
    }


def markdown(result: dict) -> str:
    """The paper's table layout: one column per object, rows hit and success rate."""
    names = [k for k in result["table"] if k != "average"]
    head = "| metric | " + " | ".join(names) + " | avg. |"
    sep = "|---" * (len(names) + 2) + "|"
    rows = []
    for metric, label in (("hit_rate", "Hit rate"), ("success_rate", "Success rate")):
        cells = [f"{100 * result['table'][n][metric]:.0f}%" for n in names + ["average"]]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join([head, sep, *rows])


def main() -> None:
    parser = argparse.ArgumentParser(description="Evaluate a dydex checkpoint per object.")
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--objects", default="train")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-randomization", action="store_true")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    result = evaluate(args.checkpoint, args.objects, args.episodes, args.seed, not args.no_randomization)
    print(markdown(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
