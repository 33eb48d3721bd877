"""Object catalogue: names, compiled geometry and mass, user object files, validation and resting height."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from dydex.assets.objects import (
    CATALOGUE,
    SIZE_SCALES,
    SIZED_OBJECTS,
    TRAIN_OBJECTS,
    UNSEEN_OBJECTS,
    ObjectSpec,
    ObjectSpecError,
    add_object_to_spec,
    get_object,
    load_object_file,
    resolve_objects,
    save_object_file,
)

EXPECTED_TRAIN = (
    "cone",
    "cube",
    "big_cube",
    "cuboid_a",
    "cuboid_b",
    "cuboid_c",
    "sphere",
    "big_sphere",
    "cylinder",
)
EXPECTED_UNSEEN = (
    "dex_cube",
    "chef_can",
    "sugar_box",
    "bottle",
    "fish_can",
    "meat_can",
    "long_cone",
    "capsule",
    "long_capsule",
)
# Published YCB dimensions (x, y, z) in metres, shorter horizontal side first, and masses in kilograms.
YCB_REAL = {
    "chef_can": ((0.102, 0.102, 0.140), 0.414),
    "sugar_box": ((0.038, 0.089, 0.175), 0.514),
    "bottle": ((0.058, 0.095, 0.190), 0.603),
    "fish_can": ((0.085, 0.085, 0.033), 0.171),
    "meat_can": ((0.050, 0.097, 0.082), 0.370),
}


def _scene(*objects: tuple[ObjectSpec, dict]) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.0, 1.0, 0.1])
    for obj, kwargs in objects:
        add_object_to_spec(spec, obj, **kwargs)
    return spec


def _body_frame_bounds(model: mujoco.MjModel, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners of a geom's axis-aligned box in its body frame, metres."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
    rot = rot.reshape(3, 3)
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = model.geom_dataid[geom]
        start = model.mesh_vertadr[mesh]
        pts = model.mesh_vert[start : start + model.mesh_vertnum[mesh]] @ rot.T + model.geom_pos[geom]
        return pts.min(axis=0), pts.max(axis=0)
    centre = model.geom_pos[geom] + rot @ model.geom_aabb[geom, :3]
    half = np.abs(rot) @ model.geom_aabb[geom, 3:]
    return centre - half, centre + half


def test_split_names_are_the_paper_lists():
    assert TRAIN_OBJECTS == EXPECTED_TRAIN
    assert UNSEEN_OBJECTS == EXPECTED_UNSEEN
    assert not set(TRAIN_OBJECTS) & set(UNSEEN_OBJECTS)
    assert tuple(CATALOGUE) == EXPECTED_TRAIN + EXPECTED_UNSEEN
    assert all(CATALOGUE[n].split == "train" for n in TRAIN_OBJECTS)
    assert all(CATALOGUE[n].split == "unseen" for n in UNSEEN_OBJECTS)


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_catalogue_object_compiles_with_stated_mass_and_extents(name):
    obj = CATALOGUE[name]
    model = _scene((obj, {})).compile()
    body = model.body("object").id
    geom = model.geom("object_geom").id
    assert model.body_geomnum[body] == 1
    assert model.body_mass[body] == pytest.approx(obj.mass, rel=1e-6)
    assert model.jnt_type[model.joint("object_joint").id] == mujoco.mjtJoint.mjJNT_FREE
    assert np.allclose(model.site_pos[model.site("object_center").id], 0.0)
    assert model.geom_friction[geom, 0] == pytest.approx(obj.friction)
    assert (model.geom_contype[geom], model.geom_conaffinity[geom]) == (8, 15)
    lo, hi = _body_frame_bounds(model, geom)
    tol = 3e-3 if obj.shape == "mesh" else 1e-3
    np.testing.assert_allclose(hi, obj.half_extents(), atol=tol)
    np.testing.assert_allclose(lo, -obj.half_extents(), atol=tol)
    # Every point of the shape lies within the bounding sphere, and the sphere is not loose.
    corner = float(np.linalg.norm(obj.half_extents()))
    assert obj.bounding_radius() <= corner + 1e-9
    assert obj.bounding_radius() >= obj.half_extents().max() - 1e-9


@pytest.mark.parametrize("name", list(YCB_REAL))
def test_ycb_meshes_match_published_dimensions(name):
    dims, mass = YCB_REAL[name]
    obj = get_object(name)
    assert obj.shape == "mesh"
    assert "CC BY 4.0" in obj.source and "YCB" in obj.source
    assert obj.mass == pytest.approx(mass)
    np.testing.assert_allclose(2.0 * obj.half_extents(), dims, atol=0.01)


def test_bounding_radius_and_inertia_numbers():
    assert get_object("sphere").bounding_radius() == pytest.approx(0.035)
    assert get_object("capsule").bounding_radius() == pytest.approx(0.06)
    assert get_object("cube").bounding_radius() == pytest.approx(0.03 * math.sqrt(3))
    assert get_object("cone").bounding_radius() == pytest.approx(math.hypot(0.035, 0.045))
    model = _scene(
        (get_object("cuboid_b"), {"name": "box"}), (get_object("cone"), {"name": "cone"})
    ).compile()
    m = 0.18
    expected_box = m / 12 * np.array([0.06**2 + 0.12**2, 0.04**2 + 0.12**2, 0.04**2 + 0.06**2])
    np.testing.assert_allclose(model.body_inertia[model.body("box").id], expected_box, rtol=1e-6)
    # A 32-sided cone is within 1 % of the smooth cone's inertia about its centre of mass (axial 3/10 m r^2,
    # lateral 3/20 m r^2 + 3/80 m h^2), which sits h/4 below the bounding-box centre.
    cone = model.body("cone").id
    m, r, h = 0.1, 0.035, 0.09
    axial, lateral = 0.3 * m * r**2, 0.15 * m * r**2 + 0.0375 * m * h**2
    np.testing.assert_allclose(np.sort(model.body_inertia[cone]), [axial, lateral, lateral], rtol=0.01)
    np.testing.assert_allclose(model.body_ipos[cone], [0.0, 0.0, -0.09 / 4], atol=1e-6)


def test_two_objects_in_one_spec_get_distinct_names():
    spec = _scene(
        (get_object("cone"), {"name": "a"}), (get_object("long_cone"), {"name": "b", "pos": (0.5, 0, 1)})
    )
    model = spec.compile()
    assert {model.mesh(i).name for i in range(model.nmesh)} == {"a_mesh", "b_mesh"}
    with pytest.raises(ObjectSpecError, match="already used"):
        add_object_to_spec(spec, get_object("cube"), name="a")


def test_collision_bitmasks_come_from_keywords():
    model = _scene((get_object("cube"), {"contype": 2, "conaffinity": 3, "condim": 4})).compile()
    geom = model.geom("object_geom").id
    assert (model.geom_contype[geom], model.geom_conaffinity[geom], model.geom_condim[geom]) == (2, 3, 4)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_user_objects_round_trip_through_files(tmp_path, suffix):
    objects = [
        ObjectSpec("puck", "cylinder", (0.04, 0.02), 0.09, friction=0.5, rgba=(0.1, 0.2, 0.3, 1.0)),
        ObjectSpec("bar", "box", (0.02, 0.03, 0.15), 0.2),
        get_object("bottle"),
    ]
    path = save_object_file(objects, tmp_path / f"objects{suffix}")
    assert load_object_file(path) == objects
    assert resolve_objects(str(path)) == objects
    assert resolve_objects(path) == objects


def test_mesh_user_object_with_relative_path_compiles(tmp_path):
    # A 40 x 60 x 100 mm box written in millimetres, as CAD tools usually export.
    trimesh.creation.box(extents=(40.0, 60.0, 100.0)).export(tmp_path / "brick.stl")
    text = (
        "objects:\n"
        "  - {name: brick, shape: mesh, mesh_file: brick.stl, mesh_scale: 0.001, mass: 0.25}\n"
        "  - name: ball\n    shape: sphere\n    size: [0.04]\n    mass: 0.06\n    friction: 1.1\n"
    )
    (tmp_path / "objs.yml").write_text(text)
    brick, ball = load_object_file(tmp_path / "objs.yml")
    assert Path(brick.mesh_file) == (tmp_path / "brick.stl").resolve()
    assert (brick.split, ball.friction) == ("user", 1.1)
    np.testing.assert_allclose(brick.half_extents(), [0.02, 0.03, 0.05], atol=1e-9)
    model = _scene((brick, {})).compile()
    assert model.body_mass[model.body("object").id] == pytest.approx(0.25, rel=1e-6)
    lo, hi = _body_frame_bounds(model, model.geom("object_geom").id)
    np.testing.assert_allclose(hi, [0.02, 0.03, 0.05], atol=1e-6)
    np.testing.assert_allclose(lo, [-0.02, -0.03, -0.05], atol=1e-6)


def test_resolve_objects_selections():
    assert [o.name for o in resolve_objects("train")] == list(EXPECTED_TRAIN)
    assert [o.name for o in resolve_objects("unseen")] == list(EXPECTED_UNSEEN)
    assert len(resolve_objects("all")) == 18
    assert [o.name for o in resolve_objects("cube")] == ["cube"]
    assert [o.name for o in resolve_objects("cube, sphere,cube")] == ["cube", "sphere"]
    assert [o.name for o in resolve_objects(["capsule", "train"])][:2] == ["capsule", "cone"]
    with pytest.raises(ObjectSpecError, match="known names: cone, cube"):
        resolve_objects(["cube", "teapot"])


def test_train_sized_is_the_training_objects_and_their_larger_copies():
    sized = resolve_objects("train_sized")
    assert [o.name for o in sized] == list(EXPECTED_TRAIN + SIZED_OBJECTS)
    assert SIZE_SCALES == (1.3, 1.6) and len(SIZED_OBJECTS) == 2 * 9 - 3
    assert "big_cube_x1.6" not in SIZED_OBJECTS and "cuboid_b_x1.6" in SIZED_OBJECTS
    copy = get_object("cuboid_b_x1.6")
    assert copy.size == (0.064, 0.096, 0.192) and copy.split == "train"
    assert copy.mass == CATALOGUE["cuboid_b"].mass and copy.shape == "box"
    assert get_object("sphere_x1.3").size == (0.0455,)
    assert not {o.name for o in sized} & set(UNSEEN_OBJECTS)  # unseen objects stay unseen
    assert "cube_x1.3" not in CATALOGUE  # the catalogue (and "all") stays the paper's 18


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"shape": "mesh", "size": (), "mesh_file": "/nonexistent/thing.stl"}, "mesh_file not found"),
        ({"shape": "mesh", "size": ()}, "mesh_file is required"),
        ({"shape": "mesh", "size": (), "mesh_file": __file__}, "mesh_file must end in"),
        ({"size": (0.05, 0.0, 0.05)}, r"size \(y\) must be > 0"),
        ({"size": (0.05, 0.05, -0.01)}, r"size \(z\) must be > 0"),
        ({"mass": 0.0}, "mass must be > 0"),
        ({"mass": -1.0}, "mass must be > 0"),
        ({"mass": "heavy"}, "mass must be a number"),
        ({"size": (0.05, 0.05)}, "size for shape 'box' must have 3 values"),
        ({"shape": "capsule", "size": (0.03, 0.05)}, r"total_length\) of a capsule must be > 2 \* radius"),
        ({"shape": "blob"}, "shape must be one of box"),
        ({"friction": -0.1}, "friction must be >= 0"),
        ({"rgba": (1.0, 0.0, 0.0, 1.5)}, r"rgba must be 4 values in \[0, 1\]"),
        ({"rgba": (1.0, 0.0, 0.0)}, "rgba must be 4 values"),
        ({"mesh_scale": 0.0}, "mesh_scale must be > 0"),
        ({"split": "test"}, "split must be one of train"),
        ({"mesh_file": "x.stl"}, "mesh_file is only used with shape 'mesh'"),
        ({"name": "has space"}, "object name must be"),
    ],
)
def test_bad_specs_name_the_field(kwargs, match):
    args = {"name": "thing", "shape": "box", "size": (0.05, 0.05, 0.05), "mass": 0.1} | kwargs
    with pytest.raises(ObjectSpecError, match=match) as err:
        ObjectSpec(**args)
    assert "\n" not in str(err.value)


def test_unknown_name_lists_known_names():
    with pytest.raises(ObjectSpecError, match="unknown object name 'teapot'.*long_capsule"):
        get_object("teapot")


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (
            {"objects": [{"name": "a", "shape": "box", "size": [0.1, 0.1, 0.1], "mass": 0.1, "colour": 1}]},
            "colour",
        ),
        (
            {"objects": [{"name": "a", "shape": "box", "size": [0.1, 0.1, 0.1]}]},
            r"missing required keys \['mass'\]",
        ),
        (
            {"objects": [{"name": "a", "shape": "mesh", "mesh_file": "gone.obj", "mass": 0.1}]},
            "mesh_file not found",
        ),
        (
            {"objects": [{"name": "a", "shape": "sphere", "size": [0.0], "mass": 0.1}]},
            r"objects\[0\].*radius",
        ),
        ({"things": []}, "exactly one key 'objects'"),
        ({"objects": []}, "objects list is empty"),
        ({"objects": [{"name": "a", "shape": "sphere", "size": [0.1], "mass": 1}] * 2}, "appears twice"),
    ],
)
def test_bad_object_files(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ObjectSpecError, match=match):
        load_object_file(path)


def test_missing_or_unparsable_object_file(tmp_path):
    with pytest.raises(ObjectSpecError, match="object file not found"):
        load_object_file(tmp_path / "nope.yaml")
    (tmp_path / "broken.yaml").write_text("objects: [\n")
    with pytest.raises(ObjectSpecError, match="could not be parsed"):
        load_object_file(tmp_path / "broken.yaml")


_QUARTER_X = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)


@pytest.mark.parametrize(
    ("name", "quat"),
    [
        ("cube", (1.0, 0.0, 0.0, 0.0)),
        ("sphere", (1.0, 0.0, 0.0, 0.0)),
        ("cylinder", (1.0, 0.0, 0.0, 0.0)),
        ("capsule", _QUARTER_X),  # on its side: upright would be balanced on a hemisphere
        ("cone", (1.0, 0.0, 0.0, 0.0)),
        ("chef_can", (1.0, 0.0, 0.0, 0.0)),
        ("meat_can", (1.0, 0.0, 0.0, 0.0)),
    ],
)
def test_dropped_object_rests_at_its_half_extent(name, quat):
    obj = get_object(name)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat))
    rest_height = float((np.abs(rot.reshape(3, 3)) @ obj.half_extents())[2])
    model = _scene((obj, {"pos": (0.0, 0.0, rest_height + 0.02), "quat": quat})).compile()
    data = mujoco.MjData(model)
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert data.qpos[2] == pytest.approx(rest_height, abs=2e-3)
    np.testing.assert_allclose(data.qpos[:2], 0.0, atol=2e-3)
    assert np.abs(data.qvel[:3]).max() < 0.01
