"""Mask labels: area ratio and centroid on synthetic masks with known answers."""

import numpy as np
import pytest

from dydex.vision.labels import mask_labels, mask_visible, object_mask


def test_single_pixel_is_at_its_centre():
    mask = np.zeros((1, 4, 8), dtype=bool)
    mask[0, 1, 6] = True  # row 1, column 6
    delta, x, y = mask_labels(mask)[0]
    assert delta == pytest.approx(1 / 32)
    assert x == pytest.approx(6.5 / 8)
    assert y == pytest.approx(1.5 / 4)


def test_rectangle_and_symmetric_masks():
    mask = np.zeros((3, 10, 20), dtype=bool)
    mask[0, 2:6, 4:10] = True  # rows 2..5, columns 4..9
    mask[1] = True  # the whole image: centred
    mask[2, 4:6, 9:11] = True  # 2 x 2 block around the centre
    out = mask_labels(mask)
    np.testing.assert_allclose(out[0], [24 / 200, 7.0 / 20, 4.0 / 10])
    np.testing.assert_allclose(out[1], [1.0, 0.5, 0.5])
    np.testing.assert_allclose(out[2], [4 / 200, 0.5, 0.5])


def test_empty_mask_gives_the_invisible_vector():
    mask = np.zeros((2, 6, 6), dtype=bool)
    mask[1, 0, 0] = True
    out = mask_labels(mask)
    assert out[0].tolist() == [0.0, 0.0, 0.0]
    assert mask_visible(mask).tolist() == [False, True]
    assert mask_visible(mask, min_pixels=2).tolist() == [False, False]


def test_labels_match_a_brute_force_mean():
    rng = np.random.default_rng(0)
    mask = rng.random((5, 7, 9)) < 0.3
    out = mask_labels(mask)
    for i in range(5):
        rows, cols = np.nonzero(mask[i])
        np.testing.assert_allclose(
            out[i], [len(rows) / 63, np.mean((cols + 0.5) / 9), np.mean((rows + 0.5) / 7)]
        )


def test_object_mask_from_geom_ids():
    seg = np.array([[[-1, 3], [3, 5]], [[5, 5], [-1, 3]]])
    np.testing.assert_array_equal(object_mask(seg, 3), [[[0, 1], [1, 0]], [[0, 0], [0, 1]]])
    np.testing.assert_array_equal(object_mask(seg, np.array([5, 5]))[1], [[1, 1], [0, 0]])


def test_wrong_inputs_are_rejected():
    with pytest.raises(ValueError, match="boolean"):
        mask_labels(np.zeros((1, 4, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        mask_labels(np.zeros((4, 4), dtype=bool))
