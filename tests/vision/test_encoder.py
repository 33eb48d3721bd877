"""The CBAM-ResNet encoder: shapes, input checks, learning on a tiny batch, checkpoint round trip."""

import numpy as np
import pytest
import torch

from dydex.vision.encoder import (
    CBAM,
    EncoderConfig,
    VisionEncoder,
    add_coords,
    count_flops,
    load_encoder,
    num_parameters,
    save_encoder,
)

TINY = EncoderConfig(channels=(8, 8, 16), hidden=16)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
    torch.manual_seed(0)


def test_output_shapes_and_dtype():
    model = VisionEncoder(TINY).eval()
    for h, w in ((32, 32), (48, 64)):
        images = np.random.default_rng(0).integers(0, 256, (3, h, w, 3), dtype=np.uint8)
        f = model(images)
        assert f.shape == (3, 8) and f.dtype == torch.float32
        assert model.predict_labels(torch.from_numpy(images)).shape == (3, 3)


@pytest.mark.parametrize(
    ("images", "error", "match"),
    [
        (np.zeros((2, 32, 32, 3), dtype=np.float32), TypeError, "uint8"),
        (torch.zeros((2, 32, 32, 3)), TypeError, "uint8"),
        (np.zeros((2, 3, 32, 32), dtype=np.uint8), ValueError, r"\(N, H, W, 3\)"),
        (np.zeros((32, 32, 3), dtype=np.uint8), ValueError, r"\(N, H, W, 3\)"),
        (np.zeros((1, 8, 8, 3), dtype=np.uint8), ValueError, "at least 16x16"),
        ([[0]], TypeError, "torch.Tensor or numpy"),
    ],
)
def test_wrong_images_get_a_clear_error(images, error, match):
    with pytest.raises(error, match=match):
        VisionEncoder(TINY)(images)


def test_cbam_gates_are_in_unit_interval_and_keep_shape():
    x = torch.randn(2, 8, 6, 5)
    cbam = CBAM(8, reduction=2, kernel=3)
    assert cbam(x).shape == x.shape
    assert torch.all((cbam.channel(x) > 0) & (cbam.channel(x) < 1))
    assert cbam.spatial(x).shape == (2, 1, 6, 5)


def test_coordinate_channels():
    grid = add_coords(torch.zeros(1, 1, 2, 4))[0, 1:]
    np.testing.assert_allclose(grid[0, 0].numpy(), [-0.75, -0.25, 0.25, 0.75])  # x, pixel centres
    np.testing.assert_allclose(grid[1, :, 0].numpy(), [-0.5, 0.5])  # y, downward


def test_a_few_adam_steps_lower_the_loss_on_a_fixed_batch():
    rng = np.random.default_rng(1)
    images = torch.from_numpy(rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8))
    labels = torch.from_numpy(rng.random((16, 3)).astype(np.float32))
    model = VisionEncoder(TINY)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(30):
        loss = torch.mean((model.predict_labels(images) - labels) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    model = VisionEncoder(TINY)
    # Move the BatchNorm statistics off their defaults so that the round trip has to carry them.
    model.train()
    model(np.random.default_rng(2).integers(0, 256, (8, 32, 32, 3), dtype=np.uint8))
    model.eval()
    images = np.random.default_rng(3).integers(0, 256, (4, 32, 32, 3), dtype=np.uint8)
    path = save_encoder(tmp_path / "enc.pt", model, {"resolution": 32})
    loaded, meta = load_encoder(path)
    assert meta == {"resolution": 32}
    assert loaded.cfg == TINY and not loaded.training
    with torch.no_grad():
        assert torch.equal(model(images), loaded(images))
        assert torch.equal(model.predict_labels(images), loaded.predict_labels(images))
    assert (tmp_path / "enc.pt.json").exists()
    path.write_bytes(b"\x9c" * 64)
    with pytest.raises(ValueError, match=f"encoder checkpoint {path} is not a readable torch checkpoint"):
        load_encoder(path)


def test_default_size_and_flops():
    model = VisionEncoder()
    assert 50_000 < num_parameters(model) < 500_000
    flops_96, flops_48 = count_flops(model, 96, 96), count_flops(model, 48, 48)
    assert 5e6 < flops_96 < 1e8
    assert flops_96 / flops_48 == pytest.approx(4.0, rel=0.1)  # convolutions scale with pixels


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="EncoderConfig.spatial_kernel"):
        EncoderConfig(spatial_kernel=4)
    with pytest.raises(ValueError, match="EncoderConfig.pooling"):
        EncoderConfig(pooling="max")
