"""The `dydex` command: one subcommand per pipeline stage, each a thin wrapper over a library call.

dydex demo                                   # the committed RGB policy: table, MP4, frame strip
dydex view --object cube --out out/view.png
dydex demos record --source scripted --episodes 180 --out out/demos.h5
dydex demos info out/demos.h5
dydex bc train --data out/demos.h5 --out out/bc
dydex bc dagger --out out/bc_dagger           # pi* by DAgger with the scripted thrower as the expert
dydex experts distill --out runs/experts_dagger   # the privileged experts into the pair's observations
dydex experts mix --thrower student --catcher expert   # which agent of a checkpoint loses the handovers
dydex experts refit --datasets runs/p1 runs/p2 --init-from runs/paired --out runs/refit   # on their labels
dydex train cpu [--iterations 200 --env.num-envs 32 --algo.lambda-reg 0 ...]   # or: train paper
dydex train --resume runs/RUN                # continue a run exactly, with its own config.json
dydex pipeline --out runs/pipeline            # every stage from nothing to the evaluated policies
dydex eval --checkpoint checkpoints/mappo_cpu_geometric --objects train --episodes 1000
dydex merge --checkpoints runs/a runs/b runs/c --out runs/merged   # one checkpoint: their mean action
dydex split --checkpoint runs/merged --out runs/split   # and back: runs/split/member<k>
dydex pair --thrower runs/a --catcher runs/b --out runs/ab   # a's thrower, b's catcher
dydex scale --checkpoint runs/ab --about runs/pass --scale 0.9 --out runs/abs   # its arm commands x 0.9
dydex export --checkpoint checkpoints/mappo_rgb --out out/export/mappo_rgb   # ONNX + manifest.json
dydex deploy sim --export out/export/mappo_rgb --episodes 20 --eval          # the runtime drives the sim

An error in what a command was given (a bad object file, a missing or damaged file, a value out
of range) prints one line and exits with status 2; `dydex --debug ...` (or DYDEX_DEBUG=1) shows
the traceback instead.
"""

from __future__ import annotations

import os
import signal
import sys
import traceback
from collections.abc import Callable
from typing import Annotated, Union

import tyro

from dydex.demos.dataset import DemosInfoConfig, info
from dydex.demos.record import RecordConfig, record
from dydex.deploy.export import DeployCheckConfig, ExportConfig, check
from dydex.deploy.export import run as run_export
from dydex.deploy.sim import DeploySimConfig
from dydex.deploy.sim import run as run_deploy_sim
from dydex.eval.ablate import AblateConfig, ablate
from dydex.eval.demo import DemoConfig, demo
from dydex.eval.evaluate import EvalConfig, ExpertEvalConfig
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
from dydex.experts.distill import ExpertDistillConfig, distill_experts
from dydex.experts.mix import MixConfig, mix
from dydex.experts.refit import RefitConfig, refit
from dydex.pipeline import PipelineConfig, pipeline
from dydex.policies.ensemble import MergeConfig, SplitConfig, merge, split
from dydex.policies.human import BCEvalConfig, BCTrainConfig, eval_bc, train_bc
from dydex.policies.human_dagger import BCDaggerConfig, dagger_bc
from dydex.policies.pairing import PairConfig, pair
from dydex.policies.scaling import ScaleConfig, scale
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
    "pipeline": (PipelineConfig, pipeline),
    "demo": (DemoConfig, demo),
    "merge": (MergeConfig, merge),
    "split": (SplitConfig, split),
    "pair": (PairConfig, pair),
    "scale": (ScaleConfig, scale),
    "plot curves": (CurvesConfig, curves),
    "plot sweep": (SweepConfig, sweep),
    "plot trajectories": (TrajectoriesConfig, trajectories),
    "plot strip": (StripConfig, frame_strip),
    "demos record": (RecordConfig, record),
    "demos info": (DemosInfoConfig, info),
    "bc train": (BCTrainConfig, train_bc),
    "bc eval": (BCEvalConfig, eval_bc),
    "bc dagger": (BCDaggerConfig, dagger_bc),
    "experts eval": (ExpertEvalConfig, run_eval),
    "experts distill": (ExpertDistillConfig, distill_experts),
    "experts mix": (MixConfig, mix),
    "experts refit": (RefitConfig, refit),
    "vision pretrain": (PretrainConfig, pretrain),
    "vision eval": (VisionEvalConfig, eval_vision),
    "vision figure": (ThrowGridConfig, throw_grid),
    "export": (ExportConfig, run_export),
    "deploy sim": (DeploySimConfig, run_deploy_sim),
    "deploy check": (DeployCheckConfig, check),
}
# The help line of each group of nested subcommands.
GROUPS = {
    "demos": "Human demonstrations: record them, summarise a file.",
    "bc": "The human policy pi*: train it (from demonstrations, or by DAgger), evaluate it.",
    "experts": "The privileged experts: evaluate, distil, mix with a checkpoint's students, refit on labels.",
    "vision": "The vision encoder: pretrain it on mask labels, evaluate it per object, draw a throw.",
    "deploy": "Deployment: check an export, drive the simulated robot through its runtime and safety layer.",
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


PROFILE_HELP = {
    "cpu": "2-core laptop sizes (64 envs, 256-256-128, 20000 iterations); docs/results.md",
    "paper": "the paper's hyperparameters (512 envs, 3x512, minibatch 4096, 10000 iterations)",
}
DESCRIPTION = (
    "dydex: a humanoid's two hands throw and catch, learned with multi-agent RL. An error in what a "
    "command was given prints one line and exits with status 2; --debug (before or after the "
    "subcommand) or DYDEX_DEBUG=1 shows its traceback."
)
USER_ERRORS = (ValueError, OSError)
"""What a user's input causes (bad values, files missing, unreadable or malformed): one line, exit 2."""


def _train_constructor(argv: list[str]) -> Callable:
    """The tyro constructor of `dydex train`: a profile subcommand (`cpu`, `paper`) whose fields
    are the defaults the flags override; with `--resume RUN`, the run's own config.json instead."""
    from dydex.rl.config import PROFILES, TrainConfig, load_run_config

    run = _flag_value(argv, "--resume")
    if run is not None:
        if argv and argv[0] in PROFILES:
            raise ValueError(
                f"--resume {run} continues the run with its own config.json; "
                f"leave out the profile {argv[0]!r}"
            )
        default = load_run_config(run)

        def resume(config=default):
            return config

        # Set here, not written in the signature: postponed annotations could not see the local names.
        resume.__annotations__ = {"config": Annotated[TrainConfig, tyro.conf.arg(name="")]}

        resume.__doc__ = f"Continue the run {run} with its config.json (flags: the budget only)."
        return resume
    profiles = tyro.extras.subcommand_type_from_defaults(
        {name: PROFILES[name]() for name in PROFILE_HELP}, PROFILE_HELP
    )

    def train(config):
        return config

    train.__annotations__ = {"config": tyro.conf.OmitSubcommandPrefixes[profiles]}

    train.__doc__ = (
        "Train the policy pair: `dydex train cpu|paper [overrides]`; `dydex train --resume RUN` "
        "continues a run exactly with its own config.json (only budget flags may be added there: "
        "--iterations, --time-budget-s, --checkpoint-every, --torch-threads, --env.num-threads; "
        "they are applied and recorded in config.json, any other flag is refused)."
    )
    return train


def _flag_value(argv: list[str], flag: str) -> str | None:
    """The value of `flag VALUE` or `flag=VALUE` in argv, None if absent."""
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None


def _run(argv: list[str]) -> None:
    from dydex.rl.config import PROFILES, TrainConfig

    tree: dict = {name: cls for name, (cls, _) in COMMANDS.items() if " " not in name}
    is_train = bool(argv) and argv[0] == "train"
    if is_train and len(argv) > 2 and argv[1] == "--profile" and argv[2] in PROFILES:
        argv = ["train", argv[2], *argv[3:]]  # the older form `train --profile NAME`
    tree["train"] = _train_constructor(argv[1:] if is_train else [])
    tree |= {name: _group(name) for name in GROUPS}
    cfg = tyro.extras.subcommand_cli_from_dict(tree, args=argv, prog="dydex", description=DESCRIPTION)
    if isinstance(cfg, TrainConfig):
        from dydex.rl.trainer import train

        print(train(cfg))
        return
    for cls, fn in COMMANDS.values():
        if type(cfg) is cls:
            result = fn(cfg)
            if isinstance(result, list | tuple):
                print("\n".join(map(str, result)))  # one path per line (`dydex split`)
            elif result is not None:
                print(result)
            return


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `dydex` console script."""
    from dydex.rl.trainer import TrainingStopped

    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv or os.environ.get("DYDEX_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    words = [a for a in argv[: 2 if argv and argv[0] in GROUPS else 1] if not a.startswith("-")]
    command = " ".join(["dydex", *words])
    try:
        _run(argv)
    except TrainingStopped as stopped:
        print(f"{command}: {stopped}", file=sys.stderr)
        raise SystemExit(128 + stopped.signum) from None
    except BrokenPipeError:  # the output went to a pipe that closed (`dydex ... | head`)
        raise SystemExit(1) from None
    except USER_ERRORS as exc:
        if debug:
            traceback.print_exc()
        print(f"{command}: error: {_one_line(exc)} (--debug for the traceback)", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        raise SystemExit(128 + signal.SIGINT) from None


if __name__ == "__main__":
    main()
