"""Pretraining: rollout frames, the demos reader, a tiny end-to-end run, per-object evaluation."""

import json

import h5py
import numpy as np
import pytest
import torch

from dydex.vision.data import (
    DemoKeys,
    Frames,
    PolicyFramesConfig,
    RolloutDataConfig,
    generate_frames,
    generate_policy_frames,
    read_demo_frames,
)
from dydex.vision.encoder import EncoderConfig, load_encoder
from dydex.vision.labels import mask_labels
from dydex.vision.pretrain import PretrainConfig, VisionEvalConfig, evaluate, mirror_half, pretrain

TINY = EncoderConfig(channels=(8, 8, 16), hidden=16)
FEW = RolloutDataConfig(envs_per_object=2, steps=6, render_every=1, segment_steps=2, toss_prob=1.0)


def tiny_run(tmp_path, **overrides) -> PretrainConfig:
    """A seconds-long pretraining run on the cube's rollout frames, cached under tmp_path."""
    base = dict(
        out=tmp_path,
        resolution=32,
        train_objects="cube",
        data=FEW,
        val_steps=3,
        encoder=TINY,
        lr=1e-3,
        batch_size=8,
        progress=False,
        cache_dir=tmp_path / "cache",
    )
    return PretrainConfig(**{**base, **overrides})


def test_rollout_frames_are_labelled_from_their_masks():
    frames = generate_frames("cube,sphere", FEW, resolution=32, seed=0)
    assert frames.images.shape == (4 * 6, 32, 32, 3) and frames.images.dtype == np.uint8
    assert frames.object_names == ["cube", "sphere"]
    assert np.bincount(frames.object_index).tolist() == [12, 12]
    delta, xy = frames.labels[:, 0], frames.labels[:, 1:]
    assert np.all((delta >= 0) & (delta < 0.5)) and np.all((xy >= 0) & (xy <= 1))
    seen = delta > 0
    assert seen.mean() > 0.5
    assert np.all(xy[~seen] == 0)  # the invisible convention
    assert xy[seen].std(axis=0).min() > 0.02  # tossed objects move around the image
    again = generate_frames("cube,sphere", FEW, resolution=32, seed=0)
    assert np.array_equal(again.images, frames.images)  # a pure function of the seed


def test_demo_reader(tmp_path):
    path = tmp_path / "demos.h5"
    rng = np.random.default_rng(0)
    masks = {}
    with h5py.File(path, "w") as f:
        for i, name in enumerate(["cube", "capsule", "cube"]):
            ep = f.create_group(f"data/demo_{i}")
            ep.attrs["object"] = name
            masks[i] = rng.random((3, 16, 16)) < 0.1
            ep.create_dataset("obs/head_rgb", data=rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8))
            ep.create_dataset("obs/head_mask", data=masks[i].astype(np.uint8))
    frames = read_demo_frames(path)
    assert len(frames) == 9 and frames.object_names == ["cube", "capsule"]
    np.testing.assert_allclose(frames.labels[3:6], mask_labels(masks[1]), rtol=1e-6)
    assert len(read_demo_frames(path, DemoKeys(), objects=["cube"])) == 6
    # per object, every 5th episode (here the first cube and the capsule episode) is held out
    held = read_demo_frames(path, part="held_out")
    assert len(held) == 6 and held.object_names == ["cube", "capsule"]
    fit = read_demo_frames(path, part="fit")
    assert fit.object_names == ["cube"] and np.array_equal(
        fit.labels, mask_labels(masks[2]).astype(np.float32)
    )
    with pytest.raises(KeyError, match="DemoKeys"):
        read_demo_frames(path, DemoKeys(rgb="obs/nope"))


def test_mirroring_flips_x_of_seen_objects_only():
    images = torch.arange(2 * 2 * 3 * 3, dtype=torch.uint8).reshape(2, 2, 3, 3)
    labels = torch.tensor([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]])
    gen = torch.Generator().manual_seed(0)
    for _ in range(10):
        x, y = mirror_half(images, labels, gen)
        for i in range(2):
            flipped = not torch.equal(x[i], images[i])
            assert torch.equal(x[i], images[i].flip(dims=(1,)) if flipped else images[i])
            if flipped and i == 0:
                assert y[0].tolist() == pytest.approx([0.1, 0.8, 0.3])
        assert y[1].tolist() == [0.0, 0.0, 0.0]


def test_tiny_pretraining_run_writes_a_loadable_checkpoint(tmp_path, capsys):
    cfg = tiny_run(
        tmp_path, run_name="tiny", unseen_objects="capsule", max_steps=12, eval_every=6, log_every=3
    )
    path = pretrain(cfg)
    run = tmp_path / "tiny"
    assert path == run / "encoder.pt"
    for name in ("config.json", "metrics.csv", "eval.md", "encoder.pt.json"):
        assert (run / name).exists()
    rows = (run / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("step,") and len(rows) == 1 + 4
    assert any(p.name.startswith("events.out.tfevents") for p in run.iterdir())
    model, meta = load_encoder(path)
    assert model.cfg == TINY and meta["resolution"] == 32 and meta["steps"] == 12
    assert set(meta["results"]) == {"train", "val", "unseen"}
    assert meta["results"]["unseen"]["capsule"]["frames"] == 2 * 3
    assert json.loads((run / "config.json").read_text())["encoder"]["channels"] == [8, 8, 16]
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 3
    table = evaluate(VisionEvalConfig(checkpoint=path, objects="cube,capsule", steps=2, envs_per_object=1))
    assert "| train objects | cube |" in table and "| unseen objects | capsule |" in table


def test_frames_concat_remaps_object_indices():
    a = Frames(
        np.zeros((2, 4, 4, 3), np.uint8), np.zeros((2, 3), np.float32), np.array([0, 1]), ["cube", "cone"]
    )
    b = Frames(np.zeros((1, 4, 4, 3), np.uint8), np.zeros((1, 3), np.float32), np.array([0]), ["cone"])
    joined = Frames.concat([a, b])
    assert joined.object_names == ["cube", "cone"] and joined.object_index.tolist() == [0, 1, 1]


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="PretrainConfig.resolution"):
        PretrainConfig(resolution=8)
    with pytest.raises(ValueError, match="RolloutDataConfig.toss_prob"):
        RolloutDataConfig(toss_prob=2.0)


def test_rollout_frames_carry_the_geometric_features_of_their_state():
    frames = generate_frames("cube,sphere", FEW, resolution=32, seed=0)
    f = frames.features
    assert f.shape == (len(frames), 8) and f.dtype == np.float32
    seen = (frames.labels[:, 0] > 0) & (f[:, 7] == 1)
    assert seen.mean() > 0.5
    # the projected centre and the mask's centroid of the same frame agree to about a pixel (1/32)
    assert np.abs(f[seen, 1:3] - frames.labels[seen, 1:3]).mean() < 0.04
    assert np.all(f[f[:, 7] == 0] == 0)  # the invisible convention
    assert np.array_equal(frames.targets("geometric"), f) and frames.targets("mask") is frames.labels
    no_state = Frames(frames.images[:2], frames.labels[:2], frames.object_index[:2], frames.object_names)
    with pytest.raises(ValueError, match="geometric features"):
        no_state.targets("geometric")


def test_mirroring_a_geometric_f_flips_its_centre_and_box():
    images = torch.zeros((1, 2, 3, 3), dtype=torch.uint8)
    f = torch.tensor([[0.01, 0.2, 0.3, 0.1, 0.2, 0.35, 0.4, 1.0]])
    gen = torch.Generator().manual_seed(0)
    seen = set()
    for _ in range(20):
        _, y = mirror_half(images, f, gen)
        seen.add(tuple(round(v, 6) for v in y[0].tolist()))
    # mirrored: x_c 0.2 -> 0.8, the box's x from [0.1, 0.35] to [0.65, 0.9]; the rest kept
    assert seen == {
        tuple(round(v, 6) for v in f[0].tolist()),
        (0.01, 0.8, 0.3, 0.65, 0.2, 0.9, 0.4, 1.0),
    }


def test_a_geometric_target_run_fits_f_itself_and_can_start_from_a_mask_encoder(tmp_path):
    common = dict(unseen_objects="", max_steps=4, eval_every=4, log_every=2)
    mask_path = pretrain(tiny_run(tmp_path, run_name="mask", **common))
    geo = EncoderConfig(target="geometric")
    path = pretrain(tiny_run(tmp_path, run_name="geo", encoder=geo, init_checkpoint=mask_path, **common))
    model, meta = load_encoder(path)
    assert model.cfg == EncoderConfig(channels=(8, 8, 16), hidden=16, target="geometric")
    assert not any(k.startswith("head.") for k in model.state_dict())
    row = meta["results"]["val"]["cube"]
    assert {"x_min", "y_max", "in_view", "visible"} <= set(row) and row["frames"] == 2 * 3
    images = torch.zeros((2, 32, 32, 3), dtype=torch.uint8)
    assert torch.equal(model.predict_targets(images), model(images))
    assert torch.equal(model.predict_labels(images), model(images)[:, :3])
    assert "| x_min |" in (tmp_path / "geo" / "eval.md").read_text()
    with pytest.raises(ValueError, match="EncoderConfig.target"):
        EncoderConfig(target="depth")
    with pytest.raises(ValueError, match="EncoderConfig.feature_dim"):
        EncoderConfig(target="geometric", feature_dim=16)


PAIR = "checkpoints/mappo_cpu_geometric"


def test_policy_frames_follow_the_pairs_own_handover():
    cfg = PolicyFramesConfig(checkpoint=PAIR, envs_per_object=2, steps=20, render_every=3)
    frames = generate_policy_frames("cube,sphere", cfg, resolution=32, seed=0)
    assert frames.images.shape == (4 * 20, 32, 32, 3) and frames.object_names == ["cube", "sphere"]
    assert np.bincount(frames.object_index).tolist() == [40, 40]
    f = frames.features.reshape(20, 4, 8)
    # the pair's own episode: the object is in view throughout (the first minute of a handover)
    # and its image centre travels from the thrower's side (right of the image, x_c > 0.5) leftward
    assert np.all(f[:, :, 7] == 1)
    assert np.all(f[0, :, 1] > 0.5) and np.all(f[-1, :, 1] < f[0, :, 1] - 0.1)
    seen = frames.labels[:, 0] > 0
    assert np.abs(frames.features[seen, 1:3] - frames.labels[seen, 1:3]).mean() < 0.04
    again = generate_policy_frames("cube,sphere", cfg, resolution=32, seed=0)
    assert np.array_equal(again.images, frames.images)
    with pytest.raises(ValueError, match="PolicyFramesConfig.render_every"):
        PolicyFramesConfig(checkpoint=PAIR, render_every=0)
    with pytest.raises(ValueError, match="PolicyFramesConfig.checkpoint"):
        generate_policy_frames("cube", PolicyFramesConfig(), resolution=32, seed=0)


def test_a_run_with_policy_frames_fits_them_and_checks_them_on_a_held_out_seed(tmp_path):
    policy = PolicyFramesConfig(checkpoint=PAIR, envs_per_object=1, steps=4)
    geo = EncoderConfig(channels=(8, 8, 16), hidden=16, target="geometric")
    common = dict(unseen_objects="", max_steps=4, eval_every=4, log_every=2, encoder=geo)
    path = pretrain(tiny_run(tmp_path, run_name="pol", policy_frames=policy, **common))
    _, meta = load_encoder(path)
    assert meta["train_frames"] == 2 * 6 + 1 * 4  # the rollout frames, then the pair's
    assert meta["results"]["val_policy"]["cube"]["frames"] == 1 * 3  # val_steps frames per env
    header = (tmp_path / "pol" / "metrics.csv").read_text().splitlines()[0]
    assert header == "step,time_s,images,train_mse,val_mse,val_policy_mse"
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 4  # rollouts and the pair's, fit and held out
