"""Domain randomisation of the object's mass: the paper's range for catalogue objects, the user's own
mass as the centre for user objects."""

import numpy as np

from dydex.assets.objects import ObjectSpec
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import HandoverEnv


def _drawn_masses(objects, n=64, **randomization) -> np.ndarray:
    env = HandoverEnv(
        EnvConfig(
            num_envs=1, objects=objects, num_threads=1, randomization=RandomizationConfig(**randomization)
        )
    )
    group = env.groups[0]
    masses = group.dr.apply(np.zeros(n, dtype=np.int64), np.random.default_rng(0))["object_mass"]
    body = group.scene.model.body(group.scene.object_body).id
    assert group.sim.expand("body_mass")[0, body] == masses[-1]  # what the sim holds is what was drawn
    env.close()
    return masses


def test_catalogue_objects_draw_the_papers_range():
    masses = _drawn_masses("cube")  # catalogue mass 0.12 kg
    assert masses.min() >= 0.3 and masses.max() <= 0.5


def test_a_user_objects_own_mass_is_the_centre_of_its_draws():
    puck = ObjectSpec(name="puck", shape="cylinder", size=(0.04, 0.02), mass=0.09)
    masses = _drawn_masses([puck])
    assert 0.09 * 0.75 <= masses.min() and masses.max() <= 0.09 * 1.25
    assert abs(masses.mean() - 0.09) < 0.005
    narrow = _drawn_masses([puck], user_mass_scale_range=(1.0, 1.0))
    np.testing.assert_allclose(narrow, 0.09)
