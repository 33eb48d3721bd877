"""Checkpoint files: the committed ones found from any directory, damaged ones named with their cause."""

from pathlib import Path

import pytest
import torch

from dydex.checkpoints import REPO_ROOT, CheckpointError, load, locate


def test_relative_paths_fall_back_to_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert locate("checkpoints/mappo_rgb") == REPO_ROOT / "checkpoints" / "mappo_rgb"
    (tmp_path / "checkpoints" / "mappo_rgb").mkdir(parents=True)
    assert locate("checkpoints/mappo_rgb") == Path("checkpoints/mappo_rgb")  # the working directory first
    with pytest.raises(FileNotFoundError, match=f"looked in {tmp_path}/nope and {REPO_ROOT}/nope"):
        locate("nope")


@pytest.mark.parametrize(
    ("content", "cause"),
    [(b"", "EOFError|Ran out of input"), (b"\x9c" * 64, "invalid load key"), (None, "zip archive")],
)
def test_damaged_checkpoints_name_the_file_and_the_cause(tmp_path, content, cause):
    path = tmp_path / "checkpoint.pt"
    if content is None:  # a real checkpoint, cut short
        torch.save({"w": torch.zeros(1000)}, path)
        content = path.read_bytes()[:2000]
    path.write_bytes(content)
    with pytest.raises(
        CheckpointError, match=f"checkpoint {path} is not a readable torch checkpoint.*({cause})"
    ):
        load(path)
    assert issubclass(CheckpointError, ValueError)  # one of the errors the CLI prints as one line
