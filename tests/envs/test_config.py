"""EnvConfig's checks of the user objects it is given: names of catalogue objects, sizes the hands
cannot hold."""

import pytest
import yaml

from dydex.assets.objects import ObjectSpecError
from dydex.envs.config import MAX_OBJECT_RADIUS, EnvConfig


def _file(tmp_path, **obj):
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({"objects": [{"name": "ball", "shape": "sphere", "mass": 0.1} | obj]}))
    return str(path)


def test_a_user_object_may_not_take_a_catalogue_name(tmp_path):
    with pytest.raises(
        ObjectSpecError, match=r"mine.yaml: objects\[0\]: name 'cube' is a catalogue object's"
    ):
        EnvConfig(objects=_file(tmp_path, name="cube", size=[0.03]))
    with pytest.raises(ObjectSpecError, match="name 'cube' is a catalogue object's"):
        EnvConfig(objects="sphere," + _file(tmp_path, name="cube", size=[0.03]))


def test_an_object_the_hands_cannot_hold_is_refused(tmp_path):
    with pytest.raises(
        ObjectSpecError, match="too large for the hands: bounding radius 2 m, allowed up to 0.25 m"
    ):
        EnvConfig(objects=_file(tmp_path, size=[2.0]))
    assert EnvConfig(objects=_file(tmp_path, size=[MAX_OBJECT_RADIUS])).objects.endswith("mine.yaml")
    assert EnvConfig(objects="train,bottle").objects == "train,bottle"  # the catalogue is not checked


def test_randomization_without_fixes_the_named_terms_and_names_an_unknown_one():
    from dydex.envs.config import RandomizationConfig

    rand = RandomizationConfig().without(("obs_noise", "joint_damping"), "X.off")
    assert rand.obs_noise_std == 0.0 and not rand.joint_damping and not rand.on("joint_damping")
    assert rand.joint_stiffness and rand.obs_bias_std == 0.001 and rand.enabled  # the rest as it was
    assert RandomizationConfig().without(()) == RandomizationConfig()
    assert "obs_noise" in RandomizationConfig.switches() and "enabled" not in RandomizationConfig.switches()
    with pytest.raises(ValueError, match=r"X.off: 'gravity' is not one of"):
        RandomizationConfig().without(("gravity",), "X.off")
