"""The `dydex` command."""


def main() -> None:
    raise SystemExit("no subcommands yet")
