"""`dydex demo` smoke run on the committed RGB policy: table, MP4s, frame strip."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import pytest

from dydex.eval.demo import DemoConfig, demo


def test_demo_smoke_run(tmp_path):
    text = demo(DemoConfig(objects="cube,capsule", episodes=1, out=tmp_path))
    assert "| Hit rate |" in text and "| Success rate |" in text
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["feature_source"] == "rgb"  # the committed policy sees rendered frames
    assert set(result["table"]) == {"cube", "capsule", "average"}
    assert all(result["table"][k]["episodes"] == 1 for k in ("cube", "capsule"))
    assert len(result["videos"]) == 2
    for path in result["videos"]:
        assert (tmp_path / "videos").exists() and imageio.get_reader(path).count_frames() >= 2
    strip = imageio.imread(tmp_path / "strip.png")
    # Six two-view columns of 320 px (4:3 external view over the 240 px head view), 4 px gaps.
    assert strip.shape == (2 * 240 + 4, 6 * 320 + 5 * 4, 3)


def test_demo_runs_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default checkpoint is the repository's checkpoints/mappo_rgb
    demo(DemoConfig(objects="cube", episodes=1))
    result = json.loads((tmp_path / "out" / "demo" / "eval.json").read_text())
    assert result["checkpoint"].endswith("checkpoints/mappo_rgb/checkpoint.pt")
    assert result["table"]["cube"]["episodes"] == 1 and (tmp_path / "out" / "demo" / "strip.png").is_file()


def test_demo_needs_at_least_one_episode():
    with pytest.raises(ValueError, match="DemoConfig.episodes must be >= 1"):
        DemoConfig(episodes=0)
    with pytest.raises(ValueError, match="DemoConfig.seed must be >= 0"):
        DemoConfig(seed=-1)
