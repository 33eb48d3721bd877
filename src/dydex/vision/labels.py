"""Pretraining labels from segmentation masks (paper §III-B.1): area ratio and centroid.

    delta = |M| / (H W)                                   (object pixels over all pixels)
    x_c = mean over (r, c) in M of (c + 1/2) / W,   y_c = mean over (r, c) in M of (r + 1/2) / H

M is the set of object pixels (row r, column c). Coordinates are those of the geometric feature
source (`dydex.envs.features`): normalised to [0, 1], x to the right, y downward, (0, 0) the
top-left corner of the image. A pixel stands for its centre, so a mask symmetric about the image
centre has centroid (0.5, 0.5), as the continuous projection x = (u + 1) / 2 gives. With no object
pixel the labels are (0, 0, 0), the geometric source's "invisible" vector.

The paper computes the centroid "via the weighted average of mask coordinates"; a binary mask
weighs every object pixel 1.
"""

from __future__ import annotations

import numpy as np

LABEL_DIM = 3
LABEL_NAMES = ("delta", "x_c", "y_c")
GEOMETRIC_NAMES = ("delta", "x_c", "y_c", "x_min", "y_min", "x_max", "y_max", "in_view")
"""The geometric feature source's f (`dydex.envs.features`; its last entry is the source's visible
flag, named apart from the tables' "visible", the share of frames with object pixels), the
encoder's "geometric" target."""
TARGETS = {"mask": LABEL_NAMES, "geometric": GEOMETRIC_NAMES}
"""What the encoder can be pretrained to regress, and the names of its parts: "mask", the paper's
(delta, x_c, y_c) from the object mask through a linear head; "geometric", f itself regressing the
geometric source's 8-vector of the frame's state."""


def _check_mask(mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 3:
        raise ValueError(f"mask must have shape (N, H, W), got {mask.shape}")
    if mask.dtype != bool:
        raise ValueError(f"mask must be a boolean array (object pixels True), got dtype {mask.dtype}")
    return mask


def object_mask(segmentation: np.ndarray, geom_id: int | np.ndarray) -> np.ndarray:
    """Object pixels of geom-id images. Shape: (N, H, W) bool.

    Args:
        segmentation: geom ids, -1 for background. Shape: (N, H, W), int.
        geom_id: the object's geom id, one for all images or one per image, Shape: (N,).
    """
    seg = np.asarray(segmentation)
    if seg.ndim != 3:
        raise ValueError(f"segmentation must have shape (N, H, W), got {seg.shape}")
    ids = np.broadcast_to(np.asarray(geom_id), (seg.shape[0],))
    return seg == ids[:, None, None]


def mask_labels(mask: np.ndarray) -> np.ndarray:
    """(delta, x_c, y_c) of each mask, zeros for an empty one. Shape: (N, 3), float64.

    Args:
        mask: object pixels. Shape: (N, H, W), bool.
    """
    mask = _check_mask(mask)
    n, h, w = mask.shape
    count = mask.sum(axis=(1, 2)).astype(np.float64)  # (N,)
    safe = np.maximum(count, 1.0)
    # Row and column sums avoid materialising coordinate grids.
    cols = (mask.sum(axis=1) * ((np.arange(w) + 0.5) / w)).sum(axis=1)  # (N,)
    rows = (mask.sum(axis=2) * ((np.arange(h) + 0.5) / h)).sum(axis=1)  # (N,)
    labels = np.stack([count / (h * w), cols / safe, rows / safe], axis=1)
    labels[count == 0] = 0.0
    return labels


def mask_visible(mask: np.ndarray, min_pixels: int = 1) -> np.ndarray:
    """Whether at least `min_pixels` object pixels are seen. Shape: (N,) bool."""
    mask = _check_mask(mask)
    return mask.sum(axis=(1, 2)) >= min_pixels
