"""The `dydex` command: one subcommand per pipeline stage, each a thin wrapper over a library call."""

from __future__ import annotations

from collections.abc import Callable

import tyro

from dydex.eval.view import ViewConfig, view

# Subcommand name -> (config dataclass, library function taking it).
COMMANDS: dict[str, tuple[type, Callable]] = {
    "view": (ViewConfig, view),
}


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `dydex` console script."""
    cfg = tyro.extras.subcommand_cli_from_dict({name: cls for name, (cls, _) in COMMANDS.items()}, args=argv)
    for cls, fn in COMMANDS.values():
        if type(cfg) is cls:
            result = fn(cfg)
            if result is not None:
                print(result)
            return
