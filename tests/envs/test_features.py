"""Geometric visual features: projection, area ratio, visibility."""

import types

import numpy as np
import pytest

from dydex.assets.objects import get_object
from dydex.envs.features import FEATURE_DIM, GeometricFeatures, NoFeatures, object_visible, surface_area


def _inputs(obj_pos, cam_mat=None):
    n = len(obj_pos)
    # A camera at the origin looking along world +x (its -z axis), world z up (its +y axis).
    mat = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]) if cam_mat is None else cam_mat
    return types.SimpleNamespace(
        object_pos=np.asarray(obj_pos, dtype=float),
        object_mat=np.tile(np.eye(3), (n, 1, 1)),
        camera_pos=np.zeros((n, 3)),
        camera_mat=np.tile(mat, (n, 1, 1)),
        object_index=np.zeros(n, dtype=int),
    )


def test_sphere_on_the_optical_axis():
    sphere = get_object("sphere")
    src = GeometricFeatures([sphere], fovy_deg=90.0)  # focal = 1
    f = src(_inputs([[0.5, 0.0, 0.0]]))
    assert f.shape == (1, FEATURE_DIM)
    r = sphere.size[0]
    # Disk of radius r / d in NDC units over the 2 x 2 NDC square.
    assert f[0, 0] == pytest.approx(np.pi * (r / 0.5) ** 2 / 4.0, rel=1e-9)
    assert f[0, 1:3] == pytest.approx([0.5, 0.5])
    # Box corners: the object's +-r extent at the nearest corner depth 0.5 - r.
    half = r / (0.5 - r)
    assert f[0, 3:5] == pytest.approx([0.5 - half / 2, 0.5 - half / 2])
    assert f[0, 5:7] == pytest.approx([0.5 + half / 2, 0.5 + half / 2])
    assert f[0, 7] == 1.0


def test_image_axes_right_and_down():
    src = GeometricFeatures([get_object("cube")], fovy_deg=90.0)
    # World +y is the camera's left, world +z its up: the object moves left and up in the image.
    f = src(_inputs([[1.0, 0.5, 0.25]]))
    assert f[0, 1] == pytest.approx(0.5 - 0.5 / 2)
    assert f[0, 2] == pytest.approx(0.5 - 0.25 / 2)


def test_invisible_objects_give_zeros():
    src = GeometricFeatures([get_object("cube")], fovy_deg=60.0)
    f = src(_inputs([[-1.0, 0.0, 0.0], [1.0, 5.0, 0.0], [1.0, 0.0, 0.0]]))
    assert np.all(f[:2] == 0.0)
    assert object_visible(f).tolist() == [False, False, True]


def test_surface_areas():
    assert surface_area(get_object("cube")) == pytest.approx(6 * 0.06**2)
    assert surface_area(get_object("cylinder")) == pytest.approx(2 * np.pi * 0.03 * (0.03 + 0.1))
    cone = get_object("cone")
    r, h = cone.size
    assert surface_area(cone) == pytest.approx(np.pi * r * (r + np.hypot(r, h)), rel=0.01)


def test_none_source_is_zero():
    f = NoFeatures()(_inputs([[1.0, 0.0, 0.0]] * 4))
    assert f.shape == (4, FEATURE_DIM) and not f.any()
