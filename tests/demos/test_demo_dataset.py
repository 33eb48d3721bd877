"""Demonstration files: record -> read round trip, crash safety, schema errors, the summary."""

import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest
import torch

from dydex.demos.dataset import (
    LOW_DIM,
    SCHEMA_VERSION,
    DemoDataset,
    DemoFileError,
    DemosInfoConfig,
    DemoWriter,
    info,
    open_demos,
)
from dydex.demos.record import RecordConfig, record


def synthetic_episode(writer, T, seed, image_size=8):
    rng = np.random.default_rng(seed)
    buf = writer.new_episode()
    for _ in range(T):
        frame = {k: rng.uniform(-1, 1, w) for k, w in LOW_DIM.items()}
        if image_size:
            frame["image"] = rng.integers(0, 256, (image_size, image_size, 3), dtype=np.uint8)
            frame["mask"] = rng.random((image_size, image_size)) < 0.2
        buf.add_frame(frame)
    return buf


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One real scripted episode, 0.1 s long (6 steps), with 32-pixel images."""
    out = tmp_path_factory.mktemp("rec") / "demos.h5"
    cfg = RecordConfig(
        episodes=1, objects="cube", num_envs=1, episode_length_s=0.1, image_size=32, out=out, num_threads=1
    )
    return record(cfg)


def test_record_read_round_trip_fields_shapes_dtypes(recorded):
    with open_demos(recorded) as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION and bool(f.attrs["finalized"])
        ep = f["episodes/ep_000000"]
        T = int(ep.attrs["length"])
        assert T == 6
        assert ep.attrs["object"] == "cube" and ep.attrs["source"] == "scripted" and ep.attrs["seed"] == 0
        assert ep.attrs["outcome"] == "miss"  # 0.1 s: still in the hand at the time-out
        for key, width in LOW_DIM.items():
            assert ep[key].shape == (T, width) and ep[key].dtype == np.float32
        assert ep["image"].shape == (T, 32, 32, 3) and ep["image"].dtype == np.uint8
        assert ep["mask"].shape == (T, 32, 32) and ep["mask"].dtype == np.uint8
        assert ep["image"].chunks == (1, 32, 32, 3) and ep["image"].compression == "gzip"
        assert ep["image"][()].std() > 5  # a real picture, not a blank
        assert 0 < ep["mask"][()].mean() < 0.5  # the object is in view and is not everything
        q_first = ep["q_throw"][0]
    ds = DemoDataset(recorded, images=True)
    assert len(ds) == 6
    item = ds[0]
    shapes = {k: (tuple(v.shape), v.dtype) for k, v in item.items()}
    assert shapes["action"] == ((13,), torch.float32)
    assert shapes["q_throw"] == ((13,), torch.float32)
    assert shapes["p_target"] == ((3,), torch.float32) and shapes["p_obj"] == ((3,), torch.float32)
    assert shapes["o_star"] == ((19,), torch.float32)
    assert shapes["image"] == ((32, 32, 3), torch.uint8) and shapes["mask"] == ((32, 32), torch.bool)
    np.testing.assert_array_equal(item["q_throw"].numpy(), q_first)
    np.testing.assert_array_equal(item["o_star"][:13].numpy(), q_first)
    assert int(item["episode"]) == 0 and int(ds[5]["step"]) == 5
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["image"].shape == (4, 32, 32, 3)


def test_info_counts_and_sizes(recorded):
    text = info(DemosInfoConfig(recorded))
    assert "1 episodes, 6 steps" in text and "finalized" in text
    assert "cube         scripted         1      6" in text
    assert "image" in text and "MB" in text


KILLED_WRITER = textwrap.dedent(
    """
    import time
    import numpy as np
    from dydex.demos.dataset import LOW_DIM, DemoWriter

    def frame(rng):
        f = {{k: rng.uniform(-1, 1, w) for k, w in LOW_DIM.items()}}
        f["image"] = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
        f["mask"] = rng.random((8, 8)) < 0.2
        return f

    rng = np.random.default_rng(0)
    w = DemoWriter.create({path!r}, {{"note": "killed"}}, image_size=8)
    for i in range(3):
        buf = w.new_episode()
        for _ in range(20 + i):
            buf.add_frame(frame(rng))
        w.save_episode(buf, object="cube", source="teleop", seed=i, outcome="miss")
    print("saved", flush=True)
    buf = w.new_episode()
    while True:  # recording the fourth episode when the kill comes
        buf.add_frame(frame(rng))
        time.sleep(0.001)
    """
)


def test_killed_writer_leaves_finished_episodes_readable(tmp_path):
    path = tmp_path / "killed.h5"
    code = KILLED_WRITER.format(path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "saved"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    ds = DemoDataset(path, images=True)
    assert list(ds.lengths) == [20, 21, 22]
    assert ds[0]["image"].shape == (8, 8, 3)
    with open_demos(path) as f:
        assert not f.attrs["finalized"] and f.attrs["num_episodes"] == 3
    assert "NOT finalized" in info(DemosInfoConfig(path))


def test_wrong_schema_and_corrupt_files_raise_clear_errors(tmp_path):
    not_hdf5 = tmp_path / "text.h5"
    not_hdf5.write_text("hello")
    with pytest.raises(DemoFileError, match="not a readable HDF5 file"):
        open_demos(not_hdf5)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["schema"] = "robomimic"
    with pytest.raises(DemoFileError, match="not a dydex demonstration file.*'schema'"):
        DemoDataset(other)
    good = tmp_path / "good.h5"
    with DemoWriter.create(good, {}, image_size=None) as w:
        w.save_episode(
            synthetic_episode(w, 4, 0, image_size=0), object="cube", source="scripted", seed=0, outcome="hit"
        )
    with h5py.File(good, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(DemoFileError, match=f"schema_version {SCHEMA_VERSION + 1}"):
        open_demos(good)
    with h5py.File(good, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION
        del f["episodes/ep_000000/q_throw"]
        f["episodes/ep_000000"].create_dataset("q_throw", data=np.zeros((4, 12), np.float32))
    with pytest.raises(DemoFileError, match=r"ep_000000 dataset 'q_throw' is \(4, 12\)"):
        open_demos(good)
    with pytest.raises(DemoFileError, match="without images"):
        with h5py.File(good, "a") as f:
            del f["episodes/ep_000000/q_throw"]
            f["episodes/ep_000000"].create_dataset("q_throw", data=np.zeros((4, 13), np.float32))
        DemoDataset(good, images=True)
    with pytest.raises(FileExistsError):
        DemoWriter.create(good, {})
    with pytest.raises(FileNotFoundError):
        open_demos(tmp_path / "missing.h5")
