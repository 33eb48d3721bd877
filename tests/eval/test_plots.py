"""Figures from a small log fixture, the lambda sweep, object paths, and the frame strip layout."""

from __future__ import annotations

import csv
import json

import imageio.v2 as imageio
import numpy as np
import pytest

from dydex.eval.metrics import Outcome
from dydex.eval.plots import (
    CurvesConfig,
    SweepConfig,
    curves,
    plot_object_paths,
    sweep,
)
from dydex.eval.video import strip


def _log(run_dir, rows: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    run_dir.mkdir(parents=True)
    with (run_dir / "progress.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["iteration", "charts/success_rate", "charts/hit_rate", "charts/samples", "charts/wall_clock_s"]
        )
        for i in range(rows):
            writer.writerow([i + 1, rng.random() * i / rows, rng.random(), 2048 * (i + 1), 1.5 * (i + 1)])


def _png(path):
    image = imageio.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert image.std() > 1.0  # something was drawn
    return image


def test_curves_from_a_log_fixture(tmp_path):
    _log(tmp_path / "a", 30, 0)
    _log(tmp_path / "b", 12, 1)
    out = curves(
        CurvesConfig(runs=[tmp_path / "a", tmp_path / "b"], labels=["A", "B"], out=tmp_path / "c.png")
    )
    _png(out)
    chained = curves(CurvesConfig(runs=[tmp_path / "a", tmp_path / "b"], chain=True, out=tmp_path / "d.png"))
    _png(chained)
    only = curves(CurvesConfig(runs=[tmp_path / "a"], success_only=True, window=5, out=tmp_path / "e.png"))
    _png(only)


def test_curves_name_what_is_missing(tmp_path):
    with pytest.raises(ValueError, match="at least one run"):
        CurvesConfig(runs=[])
    with pytest.raises(ValueError, match="one label per run"):
        CurvesConfig(runs=[tmp_path], labels=["x", "y"])
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "progress.csv").write_text("round,beta\n1,1.0\n")
    with pytest.raises(ValueError, match="no column"):
        curves(CurvesConfig(runs=[tmp_path / "r"], out=tmp_path / "x.png"))


def test_lambda_sweep_from_an_ablation_table(tmp_path):
    row = {
        "train_hit_rate": 0.5,
        "train_success_rate": 0.1,
        "unseen_hit_rate": 0.4,
        "unseen_success_rate": 0.0,
    }
    table = {
        "ours": row,
        "no_human_reg": row | {"train_success_rate": 0.3},
        "lambda_0.5": row,
        "open_loop": row,
    }
    (tmp_path / "ablation.json").write_text(json.dumps({"table": table}))
    _png(sweep(SweepConfig(ablation=tmp_path / "ablation.json", out=tmp_path / "s.png")))
    (tmp_path / "one.json").write_text(json.dumps({"table": {"ours": row}}))
    with pytest.raises(ValueError, match="two lambda_reg values"):
        sweep(SweepConfig(ablation=tmp_path / "one.json", out=tmp_path / "t.png"))


def test_object_paths_per_object(tmp_path):
    t = np.linspace(0, 0.4, 25)[:, None]
    path = np.hstack([0.3 + 0.2 * t, -0.2 + t, 1.1 + 2 * t - 4.9 * t**2])
    outcomes = [
        Outcome(name, hit, ok, 24, path=path + k * 0.01, target=np.array([0.43, 0.17, 1.25]))
        for k, (name, hit, ok) in enumerate(
            [("cube", True, True), ("cube", True, False), ("sphere", False, False)]
        )
    ]
    _png(plot_object_paths(outcomes, tmp_path / "p.png", title="fixture"))


def test_strip_layout_columns_in_time_views_stacked():
    h = 30
    frames = []
    for k in range(10):
        frame = np.full((h, h * 4 // 3 + 4 + h, 3), k, dtype=np.uint8)
        frame[:, h * 4 // 3 : h * 4 // 3 + 4] = 255
        frames.append(frame)
    image = strip(frames, count=4)
    width = h * 4 // 3
    assert image.shape == (2 * h + 4, 4 * width + 3 * 4, 3)
    # Columns show frames 0, 3, 6, 9 (evenly spread), the external view on top.
    for col, k in enumerate([0, 3, 6, 9]):
        x0 = col * (width + 4)
        assert image[0, x0, 0] == k
        assert image[h + 4 + h // 2, x0 + width // 2, 0] == k  # the head view, centred below
    with pytest.raises(ValueError, match="at least one frame"):
        strip([])
