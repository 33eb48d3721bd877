"""The `dydex` command: one subcommand per pipeline stage, each a thin wrapper over a library call.

dydex demo                                   # the committed RGB policy: table, MP4, frame strip
dydex view --object cube --out out/view.png
dydex demos record --source scripted --episodes 180 --out out/demos.h5
dydex bc train --data out/demos.h5 --out out/bc
dydex train --profile cpu [--iterations 200 --env.num-envs 32 --algo.lambda-reg 0 ...]
dydex eval --checkpoint checkpoints/mappo_cpu_geometric --objects train --episodes 1000
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Annotated, Union

import tyro

from dydex.demos.dataset import DemosInfoConfig, info
from dydex.demos.record import RecordConfig, record
from dydex.eval.ablate import AblateConfig, ablate
from dydex.eval.demo import DemoConfig, demo
from dydex.eval.evaluate import EvalConfig
from dydex.eval.evaluate import run as run_eval
from dydex.eval.plots import (
    CurvesConfig,
    StripConfig,
    SweepConfig,
    TrajectoriesConfig,
    curves,
    frame_strip,
    sweep,
    trajectories,
)
from dydex.eval.view import ViewConfig, view
from dydex.policies.human import BCEvalConfig, BCTrainConfig, eval_bc, train_bc
from dydex.rl.distill import DistillConfig, distill
from dydex.vision.figure import ThrowGridConfig, throw_grid
from dydex.vision.pretrain import PretrainConfig, VisionEvalConfig, pretrain
from dydex.vision.pretrain import evaluate as eval_vision

# Subcommand name -> (config dataclass, library function taking it). A name with a space is nested:
# "demos record" is `dydex demos record ...`.
COMMANDS: dict[str, tuple[type, Callable]] = {
    "view": (ViewConfig, view),
    "eval": (EvalConfig, run_eval),
    "distill": (DistillConfig, distill),
    "ablate": (AblateConfig, ablate),
    "demo": (DemoConfig, demo),
    "plot curves": (CurvesConfig, curves),
    "plot sweep": (SweepConfig, sweep),
    "plot trajectories": (TrajectoriesConfig, trajectories),
    "plot strip": (StripConfig, frame_strip),
    "demos record": (RecordConfig, record),
    "demos info": (DemosInfoConfig, info),
    "bc train": (BCTrainConfig, train_bc),
    "bc eval": (BCEvalConfig, eval_bc),
    "vision pretrain": (PretrainConfig, pretrain),
    "vision eval": (VisionEvalConfig, eval_vision),
    "vision figure": (ThrowGridConfig, throw_grid),
}
# The help line of each group of nested subcommands.
GROUPS = {
    "demos": "Human demonstrations: record them, summarise a file.",
    "bc": "The human policy pi*: train it, evaluate it.",
    "vision": "The vision encoder: pretrain it on mask labels, evaluate it per object, draw a throw.",
    "plot": "Figures: learning curves, the lambda_reg sweep, object paths, a two-view frame strip.",
}


def _group(name: str) -> Callable:
    """A tyro constructor taking one argument: the union of the group's subcommands."""
    leaves = []
    for key, (cls, _) in COMMANDS.items():
        group, _, leaf = key.partition(" ")
        if group == name and leaf:
            leaves.append(Annotated[cls, tyro.conf.subcommand(leaf)])

    def constructor(command):
        return command

    constructor.__doc__ = GROUPS[name]
    constructor.__annotations__ = {"command": tyro.conf.OmitSubcommandPrefixes[Union[tuple(leaves)]]}  # noqa: UP007
    return constructor


def _train(argv: list[str]) -> None:
    """`dydex train --profile NAME [overrides]`: the profile sets the defaults, flags override them."""
    from dydex.rl.config import PROFILES, TrainConfig
    from dydex.rl.trainer import train

    profile = "cpu"
    rest = list(argv)
    if "--profile" in rest:
        i = rest.index("--profile")
        if i + 1 >= len(rest) or rest[i + 1] not in PROFILES:
            raise SystemExit(f"--profile must be one of {sorted(PROFILES)}")
        profile = rest[i + 1]
        del rest[i : i + 2]
    cfg = tyro.cli(TrainConfig, default=PROFILES[profile](), args=rest, prog="dydex train")
    print(train(cfg))


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `dydex` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "train":
        _train(argv[1:])
        return
    tree: dict = {name: cls for name, (cls, _) in COMMANDS.items() if " " not in name}
    tree |= {name: _group(name) for name in GROUPS}
    cfg = tyro.extras.subcommand_cli_from_dict(tree, args=argv)
    for cls, fn in COMMANDS.values():
        if type(cfg) is cls:
            result = fn(cfg)
            if result is not None:
                print(result)
            return


if __name__ == "__main__":
    main()
