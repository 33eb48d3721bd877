"""The `dydex` command: one subcommand per pipeline stage, each a thin wrapper over a library call.

dydex view --object cube --out out/view.png
dydex train --profile cpu [--iterations 200 --env.num-envs 32 --algo.lambda-reg 0 ...]
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import tyro

from dydex.eval.view import ViewConfig, view

# Subcommand name -> (config dataclass, library function taking it).
COMMANDS: dict[str, tuple[type, Callable]] = {
    "view": (ViewConfig, view),
}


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
    cfg = tyro.extras.subcommand_cli_from_dict({name: cls for name, (cls, _) in COMMANDS.items()}, args=argv)
    for cls, fn in COMMANDS.values():
        if type(cfg) is cls:
            result = fn(cfg)
            if result is not None:
                print(result)
            return


if __name__ == "__main__":
    main()
