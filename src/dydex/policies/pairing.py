"""`dydex pair`: one checkpoint's thrower beside another's catcher, as one run.

    dydex pair --thrower runs/thrower_pass --catcher runs/split/member1 --out runs/paired

Used to train one agent on the other's behaviour (`experts distill --student-only thrower
--init-from runs/paired/checkpoint.pt`) and to evaluate the two together. The pair's env is the
thrower's (its config.json: feature source, filters, randomisation) with the catcher's frames of
q (`EnvConfig.catcher_history`) and its averaged parts (`EnvConfig.averaged`, with their weight
and trend), so a catcher that sees four frames or tracks tau_f sits beside a thrower trained
without. Each actor must read its own observation there exactly as in its own run; each critic
reads the pair's state, whose parts its own state lacked (the other agent's extra frames) enter
its first layer with weight 0 and its normaliser with the other agent's statistics of them, so
every value is the one its own critic gives on its own state.

A merge's agent comes as its merged network, its inner layers stored as their blocks; where one
agent is a merge's (of K members) and the other one network, the pair keeps that merge's record
with the other agent kept, so that `dydex merge --flatten` weighs its K members as any other's
and `dydex split` splits it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dydex.checkpoints import pack_blocks
from dydex.envs.layout import AGENTS, Layout
from dydex.policies.ensemble import inner_layers, member_count, write_run
from dydex.serialize import to_jsonable

__all__ = ["PairConfig", "pair", "widen_critic"]


@dataclass
class PairConfig:
    """One checkpoint's thrower and another's catcher as one run (module doc)."""

    thrower: Path = Path("checkpoints/mappo_cpu_geometric")
    """The checkpoint (or run directory) whose thrower the pair acts with; its config.json (its
    env, with the catcher's frames of q and averaged parts) is the pair's."""
    catcher: Path = Path("checkpoints/mappo_cpu_geometric")
    """The checkpoint whose catcher the pair acts with: the same algorithm, the same action layout,
    and its observation as it reads it in the thrower's env."""
    out: Path = Path("runs/paired")
    """Output run directory: checkpoint.pt and config.json."""


def _leaves(layout: Layout) -> dict[str, tuple[int, int]]:
    """The parts of `layout` that hold no other part, as (start, stop)."""
    spans = layout.spans()
    return {n: s for n, s in spans.items() if not any(m.startswith(f"{n}.") for m in spans)}


def widen_critic(state: dict, own: Layout, other: dict, other_layout: Layout, target: Layout) -> dict:
    """An agent's state dict (`state`, its critic on states of layout `own`) whose critic reads
    states of layout `target` with the same values: every part of `own` moves to its place in
    `target`; a part `own` lacks gets weight 0 in the first layer and, in the state normaliser,
    the mean and variance that `other` (an agent's state dict on states of `other_layout`) has for
    it. A ValueError names a part of `own` that `target` lacks or sizes otherwise."""
    if "critic.net.0.weight" not in state:
        return state
    mine, theirs, goal = _leaves(own), _leaves(other_layout), _leaves(target)
    for name, (a, b) in mine.items():
        if name not in goal or goal[name][1] - goal[name][0] != b - a:
            raise ValueError(f"pair: the critic's state part {name!r} ({b - a}) is not in the pair's state")
    weight = state["critic.net.0.weight"]
    new = dict(state)
    new["critic.net.0.weight"] = torch.zeros(weight.shape[0], target.dim, dtype=weight.dtype)
    for key in ("mean", "var"):
        stat = f"critic.state_norm.{key}"
        new[stat] = torch.zeros(target.dim, dtype=state[stat].dtype)
    for name, (a, b) in goal.items():
        source, span = (state, mine[name]) if name in mine else (other, theirs.get(name))
        if span is None or span[1] - span[0] != b - a:
            raise ValueError(f"pair: no critic of the two reads the pair's state part {name!r}")
        for key in ("mean", "var"):
            new[f"critic.state_norm.{key}"][a:b] = source[f"critic.state_norm.{key}"][span[0] : span[1]]
        if source is state:
            new["critic.net.0.weight"][:, a:b] = weight[:, span[0] : span[1]]
    return new


def _catcher_memory(thrower: Any, catcher: Any) -> dict[str, Any]:
    """The env fields the pair's env (the thrower's) takes from the catcher's: its frames of q and
    its averaged parts ("catcher.*", `EnvConfig.averaged`) with their weight and trend, beside the
    thrower's own. Two runs that both average, with other weights or trends, cannot pair."""
    mine = tuple(p for p in thrower.averaged if p.startswith("thrower."))
    theirs = tuple(p for p in catcher.averaged if p.startswith("catcher."))
    memory: dict[str, Any] = {"catcher_history": catcher.catcher_history, "averaged": mine + theirs}
    if theirs:
        gains = {k: getattr(catcher, k) for k in ("average_weight", "average_trend")}
        if mine and gains != {k: getattr(thrower, k) for k in gains}:
            raise ValueError(
                f"PairConfig: the thrower averages {list(mine)} and the catcher {list(theirs)} with other "
                f"average_weight / average_trend ({[getattr(thrower, k) for k in gains]} against "
                f"{list(gains.values())}); one env has one of each"
            )
        memory |= gains
    return memory


def pair(cfg: PairConfig) -> Path:
    """Write the pair; return its run directory (module doc)."""
    from dydex.checkpoints import load, require_keys
    from dydex.envs.layout import layout_for
    from dydex.eval.evaluate import checkpoint_file, network_sizes, run_config, run_env_config

    files = {a: checkpoint_file(Path(getattr(cfg, a))) for a in AGENTS}
    configs = {a: run_config(f) for a, f in files.items()}
    own = {a: layout_for(run_env_config(f)) for a, f in files.items()}
    memory = _catcher_memory(run_env_config(files["thrower"]), run_env_config(files["catcher"]))
    env = dataclasses.replace(run_env_config(files["thrower"]), **memory)
    target = layout_for(env)
    for a in AGENTS:
        checks = [("observations", own[a].obs[a].spans(), target.obs[a].spans())]
        checks.append(("actions", own[a].action[a].spans(), target.action[a].spans()))
        if a == "catcher":
            checks.append(("algorithm", configs[a]["algo"]["algo"], configs["thrower"]["algo"]["algo"]))
        for what, theirs, ours in checks:
            if theirs != ours:
                raise ValueError(f"PairConfig.{a}: {files[a]} has {what} {theirs}, the pair's {ours}")
    counts = {a: member_count(configs[a], a) for a in files}
    blobs = {a: load(f) for a, f in files.items()}
    for a, f in files.items():
        require_keys(blobs[a], ("agents",), f)
    agents = {}
    for a, other in (("thrower", "catcher"), ("catcher", "thrower")):
        try:
            state = widen_critic(
                blobs[a]["agents"][a],
                own[a].state,
                blobs[other]["agents"][other],
                own[other].state,
                target.state,
            )
        except ValueError as exc:
            raise ValueError(f"PairConfig.{a}: {files[a]}: {exc}") from None
        k = counts[a]
        agents[a] = state if k == 1 else pack_blocks(state, inner_layers(state), k)
    sizes = {a: network_sizes(f) for a, f in files.items()}
    widths = {a: sizes[a]["agent_hidden"].get(a, sizes[a]["hidden"]) for a in files}
    merges = [a for a, k in counts.items() if k > 1]
    record = None
    if len(merges) == 1:
        (a,) = merges
        merged = configs[a]["merge"]
        member_hidden = {b: list(merged["member_hidden"][a]) if b == a else list(widths[b]) for b in files}
        record = {
            "members": list(merged["members"]),
            "member_hidden": member_hidden,
            "kept": [b for b in files if b != a],
        }
    thrower = configs["thrower"]
    config = thrower | {"env": thrower["env"] | to_jsonable(memory)}  # write_run copies it
    out = Path(cfg.out)
    profile = f"thrower of {files['thrower']}, catcher of {files['catcher']}"
    write_run(out, agents, config, widths, widths["catcher"], profile, record)
    print(json.dumps({"out": str(out), "thrower": str(files["thrower"]), "catcher": str(files["catcher"])}))
    return out
