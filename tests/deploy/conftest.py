"""Exports of the committed checkpoints, made once per test session (a few seconds each)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
RGB = ROOT / "checkpoints" / "mappo_rgb"
GEOMETRIC = ROOT / "checkpoints" / "mappo_cpu_geometric"


@pytest.fixture(scope="session")
def exports(tmp_path_factory) -> dict[str, Path]:
    import torch

    from dydex.deploy.export import ExportConfig, export

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("exports")
    out = {}
    for name, checkpoint in (("rgb", RGB), ("geometric", GEOMETRIC)):
        export(ExportConfig(checkpoint=checkpoint, out=root / name))
        out[name] = root / name
    return out
