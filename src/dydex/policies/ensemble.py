"""`dydex merge`: several checkpoints of one architecture as one checkpoint that acts with the
mean of their actions, exactly.

    dydex merge --checkpoints runs/cat11 runs/cat10 runs/cat12 --out runs/merged
    dydex merge --checkpoints out/pi_star0 out/pi_star1 out/pi_star2 --out out/pi_star   # pi*

Students distilled apart (other seeds, other passes) make errors that differ, and their mean
action can be better than any of them (the catcher passes, docs/results.md). The mean of K MLPs
on one input is itself an MLP: their hidden layers side by side (the first layer's weights
stacked, the inner ones block-diagonal), the last layer's weights concatenated and divided by K.
Each member's input normaliser is folded into its first layer against the first member's, which
the merged network keeps; the critics' value normalisers likewise into their last layer. An agent
whose networks all members share (the catcher passes keep one thrower) is kept as it is, one
member wide. So `dydex eval`, `export`, `deploy` and `distill --teacher` read the merged checkpoint
as any other, and `train --init-from` with its widths: `algo.hidden` K times the members', and
`algo.agent_hidden` for the agents kept one wide (its config.json, which records the members
under `merge`). It equals the members' mean wherever no member's normalised input passes its clip
(±10 standard deviations). Members of one depth but other widths are merged too: each narrower
member is first widened to the widest (`pad_agent`: added units with zero weights in and out, so
its actions and values are unchanged).

A merged checkpoint given to `dydex merge` is one member, its mean action weighed as one; with
`--flatten` it counts as its members: its block-diagonal networks split back into one network per
member (`flatten_agent`; their mean is the merged network exactly), so `dydex merge --flatten
--checkpoints runs/merged runs/cat24` weighs every member alike. The inner layers are written as
their diagonal blocks (`checkpoints.pack_blocks`; `checkpoints.load` restores them): a merge of K
members of width h stores K h^2 per inner layer, not (K h)^2.

`dydex split` writes a merged checkpoint's members as run directories of their own, to train
one member further (`distill --init-from`, `experts distill --init-from`) and merge them again:

    dydex split --checkpoint checkpoints/mappo_cpu_geometric --out runs/split   # runs/split/member<k>

Member k holds the kept agents as they are and member k of the others (`flatten_agent`); the
members' mean action is the merged checkpoint's; `dydex pair` (`policies.pairing`) puts one
checkpoint's thrower beside another's catcher.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path

import torch

from dydex.checkpoints import pack_blocks
from dydex.runs import atomic_save
from dydex.serialize import write_json

__all__ = [
    "MergeConfig",
    "SplitConfig",
    "flatten_agent",
    "inner_layers",
    "member_count",
    "merge",
    "merge_agent",
    "merge_human",
    "pad_agent",
    "shared",
    "split",
    "write_run",
]


@dataclass
class MergeConfig:
    """Merge checkpoints into one that acts with their mean action (module doc)."""

    checkpoints: tuple[Path, ...] = ()
    """Two or more checkpoints (`checkpoint.pt` or its run directory) of one algorithm, network
    and observation layout, or two or more pi* (`policy.pt` or its folder, `dydex bc dagger`) of
    one network; the first one's config.json (its env) is the merged checkpoint's."""
    out: Path = Path("runs/merged")
    """Output run directory: checkpoint.pt (pi*: policy.pt) and config.json."""
    flatten: bool = False
    """A merged checkpoint among `checkpoints` counts as its members, each weighed as one of the
    others (False: as one member, its mean action). Agent checkpoints only."""

    def __post_init__(self) -> None:
        if len(self.checkpoints) < 2:
            raise ValueError(f"MergeConfig.checkpoints: give two or more, got {len(self.checkpoints)}")


def _std(state: dict, prefix: str) -> torch.Tensor:
    """A normaliser's sigma, as `RunningNorm` computes it (its eps 1e-8)."""
    return torch.sqrt(state[f"{prefix}.var"] + 1e-8)


def _linear_keys(state: dict, net: str) -> list[str]:
    """The `net`'s linear layers in order (their weight keys' prefixes)."""
    layers = sorted(int(k.split(".")[-2]) for k in state if k.startswith(f"{net}.") and k.endswith(".weight"))
    return [f"{net}.{i}" for i in layers]


def _merge_net(members: list[dict], net: str, means, stds, out_scale, out_shift) -> dict:
    """One network's merged weights. Member k normalises its input x as (x - means[k]) / stds[k],
    so it reads the first member's normalised input z as z s_0 / s_k + (m_0 - m_k) / s_k; its
    output is scaled by out_scale[k] and the sum shifted by out_shift."""
    first = members[0]
    layers = _linear_keys(first, net)
    if len(layers) < 2:
        raise ValueError(f"merge: {net} has no hidden layer")
    merged = {}
    for i, layer in enumerate(layers):
        weights = [m[f"{layer}.weight"].double() for m in members]
        biases = [m[f"{layer}.bias"].double() for m in members]
        if i == 0:
            scale = [stds[0] / s for s in stds]
            shift = [(means[0] - m) / s for m, s in zip(means, stds, strict=True)]
            w = torch.cat([wk * a for wk, a in zip(weights, scale, strict=True)], dim=0)
            b = torch.cat([bk + wk @ c for wk, bk, c in zip(weights, biases, shift, strict=True)])
        elif i < len(layers) - 1:
            w, b = torch.block_diag(*weights), torch.cat(biases)
        else:
            w = torch.cat([wk * g for wk, g in zip(weights, out_scale, strict=True)], dim=1)
            b = sum(bk * g for bk, g in zip(biases, out_scale, strict=True)) + out_shift
        merged[f"{layer}.weight"] = w.to(first[f"{layer}.weight"].dtype)
        merged[f"{layer}.bias"] = b.to(first[f"{layer}.bias"].dtype)
    return merged


def _norm_net(members: list[dict], net: str, norm: str, out_scale, out_shift) -> dict:
    """`_merge_net` for networks behind a `RunningNorm` called `norm`."""
    means = [m[f"{norm}.mean"].double() for m in members]
    stds = [_std(m, norm).double() for m in members]
    return _merge_net(members, net, means, stds, out_scale, out_shift)


def shared(members: list[dict]) -> bool:
    """Whether all members hold one agent's networks exactly (their mean is that agent)."""
    first = members[0]
    return all(set(m) == set(first) and all(torch.equal(m[n], first[n]) for n in first) for m in members[1:])


def _check_same_network(members: list[dict], what: str) -> None:
    """A ValueError unless every member's state dict has the first's keys and shapes."""
    first = members[0]
    for i, m in enumerate(members[1:], start=1):
        if set(m) != set(first) or any(m[n].shape != first[n].shape for n in first):
            raise ValueError(f"merge: {what} {i} has another network than {what} 0")


def merge_agent(members: list[dict]) -> dict:
    """One agent's state dict (actor and critic, as `rl.mappo` saves them) from its members'."""
    k = len(members)
    first = members[0]
    _check_same_network(members, "member")
    state = copy.deepcopy(first)
    state.update(_norm_net(members, "actor.net", "actor.obs_norm", [1.0 / k] * k, 0.0))
    state["actor.log_std"] = torch.stack([m["actor.log_std"] for m in members]).mean(0)
    if "critic.net.0.weight" in first:
        # Values in return units: mean_k (s_k v_k + m_k); the merged critic's normalised value is
        # that less m_0, over s_0.
        v0, vm0 = _std(first, "critic.value_norm"), first["critic.value_norm.mean"]
        scale = [(_std(m, "critic.value_norm") / (k * v0)).double() for m in members]
        shift = (sum(m["critic.value_norm.mean"] for m in members) / k - vm0).double() / v0
        state.update(_norm_net(members, "critic.net", "critic.state_norm", scale, shift))
    return state


def flatten_agent(state: dict, member_hidden: list[int], k: int) -> list[dict]:
    """The `k` members of a merged agent (`merge_agent`'s state dict, its members `member_hidden`
    wide), one state dict each, whose mean action and value are the merged agent's: member j's
    rows and diagonal blocks, the merged normalisers, its last layer's columns times k and the
    merged last bias."""
    members = [
        {n: v.clone() for n, v in state.items() if not n.startswith(("actor.net.", "critic.net."))}
        for _ in range(k)
    ]
    for net in ("actor.net", "critic.net"):
        layers = _linear_keys(state, net)
        widths = [state[f"{layer}.weight"].shape[0] for layer in layers[:-1]]
        if widths != [k * h for h in member_hidden]:
            raise ValueError(f"merge: {net} is {widths} wide, not {k} members of {list(member_hidden)}")
        span = [0, *member_hidden]  # the inputs of layer i are member_hidden[i - 1] per member
        for j, member in enumerate(members):
            for i, layer in enumerate(layers):
                w, b = state[f"{layer}.weight"], state[f"{layer}.bias"]
                cols = slice(j * span[i], (j + 1) * span[i]) if i else slice(None)
                if i < len(layers) - 1:
                    rows = slice(j * member_hidden[i], (j + 1) * member_hidden[i])
                    member[f"{layer}.weight"], member[f"{layer}.bias"] = (
                        w[rows, cols].clone(),
                        b[rows].clone(),
                    )
                else:
                    member[f"{layer}.weight"], member[f"{layer}.bias"] = k * w[:, cols], b.clone()
    return members


def pad_agent(state: dict, hidden: list[int]) -> dict:
    """An agent's state dict with its actor's and critic's hidden layers `hidden` wide: the added
    units have zero weights in and out, so its actions and values are unchanged."""
    state = dict(state)
    for net in ("actor.net", "critic.net"):
        layers = _linear_keys(state, net)
        widths = [state[f"{layer}.weight"].shape[0] for layer in layers[:-1]]
        if len(widths) != len(hidden) or any(w > h for w, h in zip(widths, hidden, strict=True)):
            raise ValueError(f"merge: {net} is {widths} wide, which does not fit in {list(hidden)}")
        for i, layer in enumerate(layers):
            rows = hidden[i] - widths[i] if i < len(widths) else 0
            cols = hidden[i - 1] - widths[i - 1] if i else 0
            state[f"{layer}.weight"] = torch.nn.functional.pad(state[f"{layer}.weight"], (0, cols, 0, rows))
            state[f"{layer}.bias"] = torch.nn.functional.pad(state[f"{layer}.bias"], (0, rows))
    return state


def merge_human(members: list[dict]) -> dict:
    """pi*'s state dict (`policies.human.HumanPolicy`) acting with its members' mean action; its
    sigma is their geometric mean, as an agent's log sigma is the members' mean."""
    k = len(members)
    _check_same_network(members, "pi*")
    state = copy.deepcopy(members[0])
    means = [m["obs_mean"].double() for m in members]
    stds = [m["obs_std"].double() for m in members]
    state.update(_merge_net(members, "net", means, stds, [1.0 / k] * k, 0.0))
    state["std"] = torch.stack([m["std"].log() for m in members]).mean(0).exp()
    return state


def _human_dir(path: Path) -> Path | None:
    """The pi* folder `path` names (its policy.pt or the folder), or None for another checkpoint."""
    from dydex.checkpoints import candidates
    from dydex.policies.human import CHECKPOINT, CONFIG

    for p in candidates(path):
        folder = p.parent if p.name == CHECKPOINT else p
        if (folder / CHECKPOINT).is_file() and (folder / CONFIG).is_file():
            return folder
    return None


def _merge_humans(folders: list[Path], out: Path) -> Path:
    from dydex.checkpoints import load
    from dydex.policies.human import CHECKPOINT, CONFIG

    configs = [json.loads((f / CONFIG).read_text()) for f in folders]
    for f, c in zip(folders[1:], configs[1:], strict=True):
        if c["policy"] != configs[0]["policy"]:
            raise ValueError(
                f"MergeConfig.checkpoints: {f} has network {c['policy']}, {folders[0]} {configs[0]['policy']}"
            )
    states = [load(f / CHECKPOINT, "human policy", weights_only=True, map_location="cpu") for f in folders]
    state = merge_human(states)
    state = pack_blocks(state, _linear_keys(state, "net")[1:-1], len(folders))
    config = copy.deepcopy(configs[0])
    config["policy"]["hidden"] = [len(folders) * h for h in configs[0]["policy"]["hidden"]]
    config["std"] = state["std"].tolist()
    config["merge"] = {"members": [str(f) for f in folders], "member_hidden": configs[0]["policy"]["hidden"]}
    out.mkdir(parents=True, exist_ok=True)
    atomic_save(state, out / CHECKPOINT)
    write_json(out / CONFIG, config)
    print(json.dumps({"out": str(out), "members": [str(f) for f in folders]}))
    return out


def merge(cfg: MergeConfig) -> Path:
    """Write the merged checkpoint; return its run directory."""
    humans = [_human_dir(Path(c)) for c in cfg.checkpoints]
    if any(h is not None for h in humans):
        if not all(humans):
            odd = next(c for c, h in zip(cfg.checkpoints, humans, strict=True) if h is None)
            raise ValueError(
                f"MergeConfig.checkpoints: {odd} is no pi* (no policy.pt); merge pi* with pi* only"
            )
        if cfg.flatten:
            raise ValueError("MergeConfig.flatten: merges of agent checkpoints only, not of pi*")
        return _merge_humans(humans, Path(cfg.out))
    from dydex.checkpoints import load, require_keys
    from dydex.envs.layout import layout_for
    from dydex.eval.evaluate import checkpoint_file, run_config, run_env_config

    files = [checkpoint_file(Path(c)) for c in cfg.checkpoints]
    configs = [run_config(f) for f in files]
    first = configs[0]
    layout = layout_for(run_env_config(files[0])).spans()
    widths = [_member_widths(c, cfg.flatten) for c in configs]
    for f, c, w in zip(files[1:], configs[1:], widths[1:], strict=True):
        for what, theirs, ours in (
            ("algorithm", c["algo"]["algo"], first["algo"]["algo"]),
            ("hidden layers", {a: len(h) for a, h in w.items()}, {a: len(h) for a, h in widths[0].items()}),
            ("observations", layout_for(run_env_config(f)).spans(), layout),
        ):
            if theirs != ours:
                raise ValueError(f"MergeConfig.checkpoints: {f} has {what} {theirs}, {files[0]} {ours}")
    blobs = [load(f) for f in files]
    for f, b in zip(files, blobs, strict=True):
        require_keys(b, ("agents",), f)
    # Each agent's members as wide as the widest, layer by layer.
    member_hidden = {a: [max(h) for h in zip(*(w[a] for w in widths), strict=True)] for a in widths[0]}
    members: dict[str, list[dict]] = {a: [] for a in blobs[0]["agents"]}
    for c, b, w in zip(configs, blobs, widths, strict=True):
        for a in members:
            k = member_count(c, a) if cfg.flatten else 1
            own = [b["agents"][a]] if k == 1 else flatten_agent(b["agents"][a], w[a], k)
            members[a] += [s if w[a] == member_hidden[a] else pad_agent(s, member_hidden[a]) for s in own]
    kept = [a for a, m in members.items() if shared(m)]
    agents = {
        a: copy.deepcopy(m[0]) if a in kept else pack_blocks(merge_agent(m), inner_layers(m[0]), len(m))
        for a, m in members.items()
    }
    count = max(len(m) for m in members.values())
    widths = {a: list(w) if a in kept else [len(members[a]) * h for h in w] for a, w in member_hidden.items()}
    hidden = next((widths[a] for a in agents if a not in kept), [count * h for h in first["algo"]["hidden"]])
    own = [c.get("merge", {}).get("members") if cfg.flatten else None for c in configs]
    paths = [m for f, o in zip(files, own, strict=True) for m in (o or [str(f)])]
    config = copy.deepcopy(first)
    config["algo"]["hidden"] = hidden
    config["algo"]["agent_hidden"] = {a: w for a, w in widths.items() if w != hidden}
    config["merge"] = {"members": paths, "member_hidden": member_hidden, "kept": kept}
    config["profile"] = f"mean action of {count} checkpoints"
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    blob = {"agents": agents} | ({"algorithm": blobs[0]["algorithm"]} if "algorithm" in blobs[0] else {})
    atomic_save(blob, out / "checkpoint.pt")
    write_json(out / "config.json", config)
    print(json.dumps({"out": str(out), "members": paths, "kept": kept}))
    return out


def _member_widths(config: dict, flatten: bool) -> dict[str, list[int]]:
    """Each agent's hidden widths in a run's config.json, per member where it is a merge and
    `flatten`."""
    algo = config["algo"]
    if flatten and "merge" in config:
        return {a: list(w) for a, w in config["merge"]["member_hidden"].items()}
    from dydex.envs.layout import AGENTS

    return {a: list(algo.get("agent_hidden", {}).get(a, algo["hidden"])) for a in AGENTS}


def member_count(config: dict, agent: str) -> int:
    """How many members the run's `agent` is the mean of (1 unless it is a merge's, not kept)."""
    merged = config.get("merge")
    return 1 if merged is None or agent in merged.get("kept", []) else len(merged["members"])


def inner_layers(state: dict) -> list[str]:
    """The hidden-to-hidden layers of an agent's actor and critic (block-diagonal in a merge)."""
    return [layer for net in ("actor.net", "critic.net") for layer in _linear_keys(state, net)[1:-1]]


@dataclass
class SplitConfig:
    """Write a merged checkpoint's members as run directories of their own (module doc)."""

    checkpoint: Path = Path("checkpoints/mappo_cpu_geometric")
    """A `dydex merge` checkpoint (`checkpoint.pt` or its run directory) of agents."""
    out: Path = Path("runs/split")
    """Output folder: OUT/member<k>, k = 1 ... the member count, each a checkpoint.pt and config.json."""


def split(cfg: SplitConfig) -> list[Path]:
    """Write the members of `cfg.checkpoint`; return their run directories."""
    from dydex.checkpoints import load, require_keys
    from dydex.eval.evaluate import checkpoint_file, run_config

    file = checkpoint_file(Path(cfg.checkpoint))
    config = run_config(file)
    if "merge" not in config:
        raise ValueError(f"SplitConfig.checkpoint: {file} is no merge (its config.json has no 'merge')")
    blob = load(file)
    require_keys(blob, ("agents",), file)
    member_hidden = config["merge"]["member_hidden"]
    kept = config["merge"].get("kept", [])
    k = len(config["merge"]["members"])
    split_agents = {
        a: [state] * k if a in kept else flatten_agent(state, member_hidden[a], k)
        for a, state in blob["agents"].items()
    }
    merged = [a for a in split_agents if a not in kept]
    hidden = member_hidden[merged[0]] if merged else config["algo"]["hidden"]
    runs = [Path(cfg.out) / f"member{j + 1}" for j in range(k)]
    for j, run in enumerate(runs):
        agents = {a: states[j] for a, states in split_agents.items()}
        write_run(run, agents, config, member_hidden, hidden, f"member {j + 1} of {k} of {file}")
    print(json.dumps({"checkpoint": str(file), "members": [str(r) for r in runs], "kept": kept}))
    return runs


def write_run(
    out: Path, agents: dict, config: dict, widths: dict, hidden, profile: str, merged: dict | None = None
) -> None:
    """One run directory of `agents` (`split`'s members, `pairing.pair`): `config` with `merged` as its
    merge record (None: none), its networks `hidden` wide and the agents of other `widths` in
    `agent_hidden`."""
    config = copy.deepcopy({k: v for k, v in config.items() if k != "merge"})
    config["algo"]["hidden"] = list(hidden)
    config["algo"]["agent_hidden"] = {a: list(w) for a, w in widths.items() if list(w) != list(hidden)}
    config["profile"] = profile
    if merged is not None:
        config["merge"] = merged
    out.mkdir(parents=True, exist_ok=True)
    atomic_save({"agents": agents, "algorithm": config["algo"]["algo"]}, out / "checkpoint.pt")
    write_json(out / "config.json", config)
