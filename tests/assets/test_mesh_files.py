"""Unreadable mesh files: the reason is trimesh's, never a missing optional dependency of it."""

import importlib.util

import numpy as np
import pytest

from dydex.assets.objects import ObjectSpec, ObjectSpecError


def test_the_mesh_readers_dependencies_are_installed():
    # trimesh decodes text STL/OBJ files with charset_normalizer, an optional dependency of it.
    assert importlib.util.find_spec("charset_normalizer") is not None


@pytest.mark.parametrize("suffix", [".stl", ".obj"])
def test_a_corrupt_mesh_file_is_a_clear_error(tmp_path, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 300, dtype=np.uint8).tobytes())
    obj = ObjectSpec(name="junk", shape="mesh", size=(), mass=0.1, mesh_file=str(path))
    with pytest.raises(ObjectSpecError, match="object 'junk': mesh_file could not be read") as err:
        obj.mesh_data()
    assert "No module named" not in str(err.value)
