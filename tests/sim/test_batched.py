"""BatchedSim against plain mj_step loops, analytic free fall, contact sensors and failure reporting."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dydex.sim import BatchedSim, add_contact_sensor, contact_sensor_layout, step_reproduces

H = 0.01  # s, timestep of the test models
G = 9.81  # m/s^2

BOX_XML = f"""
<mujoco>
  <option timestep="{H}" gravity="0 0 -{G}"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="box" pos="0 0 1">
      <freejoint name="box_joint"/>
      <geom name="box_geom" type="box" size="0.05 0.05 0.05" mass="0.5"/>
    </body>
    <body name="ball" pos="2 0 0.1">
      <freejoint/>
      <geom name="ball_geom" type="sphere" size="0.1" mass="1"/>
    </body>
  </worldbody>
  <keyframe>
    <key name="resting" qpos="0 0 0.049 1 0 0 0  2 0 0.099 1 0 0 0"/>
  </keyframe>
</mujoco>
"""

ARM_XML = f"""
<mujoco>
  <option timestep="{H}" integrator="implicitfast"/>
  <default><joint armature="0.01"/></default>
  <worldbody>
    <body name="link1" pos="0 0 1">
      <joint name="shoulder" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
      <body name="link2" pos="0.3 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.025" mass="0.5"/>
        <site name="tip" pos="0.25 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity joint="shoulder" kv="5"/>
    <velocity joint="elbow" kv="2"/>
  </actuator>
  <sensor>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
    <jointvel name="elbow_vel" joint="elbow"/>
  </sensor>
  <keyframe>
    <key name="bent" qpos="0.3 -0.8"/>
  </keyframe>
</mujoco>
"""


def box_model() -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_string(BOX_XML)
    add_contact_sensor(spec, "floor_box", geom1="floor", body2="box", data=("found", "force"), num=2)
    add_contact_sensor(spec, "box_any", subtree1="box", data=("found", "dist"))
    add_contact_sensor(spec, "box_net", body2="box", data=("found", "force"), reduce="netforce")
    add_contact_sensor(spec, "ball_box", body1="ball", geom2="box_geom")
    return spec.compile()


def arm_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(ARM_XML)


def controls(num_envs: int, nu: int, nstep: int, seed: int = 0) -> np.ndarray:
    """Smooth random velocity targets. Shape: (nstep, num_envs, nu), rad/s."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0.0, 0.3, (nstep, num_envs, nu)), axis=0)


def plain_rollout(model: mujoco.MjModel, ctrl: np.ndarray) -> dict[str, np.ndarray]:
    """mj_step loop on one MjData. ctrl: (nstep, nu). Records state, derived fields as mj_step leaves
    them ("lag_*": at the state before the step) and recomputed at the new state ("cur_*")."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    out: dict[str, list] = {
        key: [] for key in ("qpos", "lag_xpos", "lag_sensordata", "cur_xpos", "cur_sensordata")
    }
    for u in ctrl:
        data.ctrl[:] = u
        mujoco.mj_step(model, data)
        out["qpos"].append(data.qpos.copy())
        out["lag_xpos"].append(data.xpos.copy())
        out["lag_sensordata"].append(data.sensordata.copy())
        # recomputing the stages leaves the trajectory unchanged: mj_step starts from scratch
        mujoco.mj_fwdPosition(model, data)
        mujoco.mj_sensorPos(model, data)
        mujoco.mj_fwdVelocity(model, data)
        mujoco.mj_sensorVel(model, data)
        out["cur_xpos"].append(data.xpos.copy())
        out["cur_sensordata"].append(data.sensordata.copy())
    return {key: np.array(value) for key, value in out.items()}


def test_bound_array_shapes():
    model = box_model()
    sim = BatchedSim(model, num_envs=3, num_threads=2)
    n = 3
    expected = {
        "qpos": (n, model.nq),
        "qvel": (n, model.nv),
        "ctrl": (n, model.nu),
        "act": (n, model.na),
        "time": (n,),
        "qacc": (n, model.nv),
        "sensordata": (n, model.nsensordata),
        "xpos": (n, model.nbody, 3),
        "xquat": (n, model.nbody, 4),
        "site_xpos": (n, model.nsite, 3),
        "site_xmat": (n, model.nsite, 9),
        "geom_xpos": (n, model.ngeom, 3),
        "actuator_force": (n, model.nu),
        "qfrc_actuator": (n, model.nv),
        "ncon": (n,),
    }
    for name, shape in expected.items():
        assert getattr(sim, name).shape == shape, name
    assert sim.ncon.dtype == np.int32
    assert sim.sensor("floor_box").shape == (n, 8)
    assert sim.contact_force("floor_box").shape == (n, 2, 3)
    assert sim.contact_found("box_any").shape == (n,)
    assert sim.get_state().shape == (n, mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
    assert sim.qpos.flags.writeable and not sim.xpos.flags.writeable


MODES = [(False, False), (False, True), (True, False), (True, True)]  # (persistent, current_derived)


@pytest.mark.parametrize(("persistent", "current"), MODES)
def test_matches_plain_mj_step_loop(persistent, current):
    model = arm_model()
    num_envs, nstep = 5, 60
    ctrl = controls(num_envs, model.nu, nstep)
    ctrl[:, 3] = ctrl[:, 0]  # envs 0 and 3 get identical controls
    sim = BatchedSim(model, num_envs, num_threads=2, persistent=persistent, current_derived=current)
    qpos = np.empty((nstep, num_envs, model.nq))
    xpos = np.empty((nstep, num_envs, model.nbody, 3))
    sensordata = np.empty((nstep, num_envs, model.nsensordata))
    for k in range(nstep):
        sim.step(ctrl[k])
        qpos[k], xpos[k], sensordata[k] = sim.qpos, sim.xpos, sim.sensordata
    for env in range(num_envs):
        ref = plain_rollout(model, ctrl[:, env])
        np.testing.assert_array_equal(qpos[:, env], ref["qpos"])
        derived = "cur_" if current else "lag_"
        np.testing.assert_array_equal(xpos[:, env], ref[derived + "xpos"])
        np.testing.assert_array_equal(sensordata[:, env], ref[derived + "sensordata"])
    np.testing.assert_array_equal(qpos[:, 0], qpos[:, 3])
    assert np.abs(qpos[-1, 0] - qpos[-1, 1]).max() > 1e-3  # different controls did act
    np.testing.assert_allclose(sim.time, nstep * H, rtol=0, atol=1e-12)
    # the named sensor slices are the site position and joint velocity
    np.testing.assert_array_equal(sim.sensor("tip_pos"), sim.site_xpos[:, 0])
    sim.forward()
    np.testing.assert_array_equal(sim.sensor("elbow_vel")[:, 0], sim.qvel[:, 1])


def test_reset_subset_leaves_other_envs_untouched():
    model = arm_model()
    sim = BatchedSim(model, 4, num_threads=2)
    for u in controls(4, model.nu, 30):
        sim.step(u)
    before = sim.get_state()
    xpos_before = sim.xpos.copy()
    sim.reset([3, 1])
    after = sim.get_state()
    fresh = BatchedSim(model, 1, num_threads=1)
    for env in (1, 3):
        np.testing.assert_array_equal(after[env], fresh.get_state()[0])
        np.testing.assert_array_equal(sim.xpos[env], fresh.xpos[0])
    for env in (0, 2):
        np.testing.assert_array_equal(after[env], before[env])
        np.testing.assert_array_equal(sim.xpos[env], xpos_before[env])
    sim.reset(np.array([True, False, False, False]), keyframe="bent")
    np.testing.assert_array_equal(sim.qpos[0], [0.3, -0.8])
    np.testing.assert_array_equal(sim.qvel[0], 0.0)
    assert sim.time[0] == 0.0 and sim.time[2] == pytest.approx(30 * H)
    sim.reset([2], keyframe=0)
    np.testing.assert_array_equal(sim.qpos[2], [0.3, -0.8])
    sim.reset([])  # no-op
    with pytest.raises(ValueError):
        sim.reset([4])


def test_state_round_trip_reproduces_trajectory():
    model = box_model()
    sim = BatchedSim(model, 3, num_threads=2)
    sim.qvel[:, 0] = [0.5, -1.0, 2.0]  # slide and tumble on landing
    sim.qvel[:, 4] = [3.0, 0.0, -4.0]
    for _ in range(40):
        sim.step()
    saved = sim.get_state()

    def run() -> np.ndarray:
        out = []
        for _ in range(60):
            sim.step()
            out.append(sim.get_state())
        return np.array(out)

    first = run()
    sim.set_state(saved)
    second = run()
    np.testing.assert_array_equal(first, second)
    # one env's state copied into another evolves identically
    sim.set_state(saved[[0]], env_ids=[2])
    np.testing.assert_array_equal(sim.get_state([2]), saved[[0]])
    sim.set_state(saved[[0, 0]], env_ids=[1, 0])
    for _ in range(10):
        sim.step()
    np.testing.assert_array_equal(sim.get_state([0]), sim.get_state([2]))
    assert step_reproduces(sim).all()
    with pytest.raises(ValueError, match="state"):
        sim.set_state(saved[:2])


def test_expanded_masses_match_single_model_runs():
    model = arm_model()
    masses = np.array([0.5, 1.0, 3.0])  # kg, link2
    damping = np.array([0.1, 0.5, 0.1])  # N m s/rad, elbow
    sim = BatchedSim(model, 3, num_threads=2)
    sim.expand("body_mass")[:, 2] = masses
    sim.expand("dof_damping")[:, 1] = damping
    sim.set_const()
    ctrl = controls(1, model.nu, 50)[:, 0]
    for u in ctrl:
        sim.step(np.broadcast_to(u, (3, model.nu)))
    for env in range(3):
        single = arm_model()
        single.body_mass[2] = masses[env]
        single.dof_damping[1] = damping[env]
        mujoco.mj_setConst(single, mujoco.MjData(single))
        ref = plain_rollout(single, ctrl)
        np.testing.assert_allclose(sim.qpos[env], ref["qpos"][-1], rtol=0, atol=1e-12)
        assert sim.get_model(env).body_mass[2] == masses[env]
    assert np.abs(sim.qpos[0] - sim.qpos[2]).max() > 1e-2
    assert np.abs(sim.qpos[0] - sim.qpos[1]).max() > 1e-3


def test_free_fall_follows_semi_implicit_euler():
    """Semi-implicit Euler: v_k = v0 - g h k, z_n = z0 + h sum_{k=1..n} v_k.

    Summing gives z_n = z0 + v0 t - g t^2 / 2 - g h t / 2 with t = n h: the analytic parabola plus
    a drift of exactly -g h t / 2 (first order in h), and v_n = v0 - g t exactly.
    """
    model = box_model()
    num_envs = 3
    sim = BatchedSim(model, num_envs, num_threads=2)
    z0, v0 = 3.0, np.array([0.0, 2.0, 5.0])
    sim.qpos[:, 2] = z0
    sim.qvel[:, 2] = v0
    sim.qvel[:, 0] = 0.7  # horizontal drift: x = v t exactly
    sim.forward()
    nstep = 60
    for n in range(1, nstep + 1):
        sim.step()
        t = n * H
        analytic = z0 + v0 * t - G * t**2 / 2
        np.testing.assert_allclose(sim.qpos[:, 2], analytic - G * H * t / 2, rtol=0, atol=1e-9)
        assert np.all(np.abs(sim.qpos[:, 2] - analytic) <= G * H * t / 2 + 1e-9)
        np.testing.assert_allclose(sim.qvel[:, 2], v0 - G * t, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sim.qpos[:, 0], 0.7 * t, rtol=0, atol=1e-9)
    assert not sim.contact_found("box_any").any()


@pytest.mark.parametrize("current", [False, True])
def test_contact_sensor_found_exactly_when_resting(current):
    model = box_model()
    layout = contact_sensor_layout(model, "floor_box")
    assert (layout.num, layout.slot_size, layout.offsets) == (2, 4, {"found": 0, "force": 1})
    sim = BatchedSim(model, 2, num_threads=2, persistent=current, current_derived=current)
    sim.reset(keyframe="resting")
    sim.qpos[1, 2] = 0.3  # env 1: box dropped from 0.3 m, lands after ~0.23 s
    sim.forward()
    half, mass = 0.05, 0.5
    was_in_air, landed = True, False
    for _ in range(150):
        sim.step()
        in_air = bool(sim.qpos[1, 2] - half > 0.0)  # no margin: contact iff the box touches
        # by default every sensor describes the state before the last substep; with current derived
        # fields a position-stage sensor (found, dist) describes the current state, while one reporting
        # force is evaluated at the acceleration stage, on the last substep's contacts
        assert sim.contact_found("box_any").tolist() == [True, not (in_air if current else was_in_air)]
        assert sim.contact_found("floor_box").tolist() == [True, not was_in_air]
        if was_in_air:
            np.testing.assert_array_equal(sim.contact_force("floor_box")[1], 0.0)
        assert not sim.contact_found("ball_box").any()
        landed |= not in_air
        was_in_air = in_air
    assert landed
    # at rest: 4 box-plane contacts, the net contact force carries the weight
    np.testing.assert_array_equal(sim.contact_count("floor_box"), [4, 4])
    np.testing.assert_allclose(sim.contact_force("box_net")[:, 0, 2], mass * G, rtol=1e-3)
    assert np.all(sim.contact_force("floor_box")[:, :, 0] > 0)  # normal force pushes box up
    np.testing.assert_array_equal(sim.ncon, [5, 5])  # 4 box corners + the ball
    debug = sim.contacts(1)
    assert len(debug) == 5
    assert sum(c.force[0] for c in debug if "box_geom" in (c.geom1, c.geom2)) == pytest.approx(
        mass * G, rel=1e-3
    )


@pytest.mark.parametrize("persistent", [True, False])
def test_unstable_env_is_isolated(persistent):
    model = arm_model()
    ctrl = controls(3, model.nu, 20)
    ref = BatchedSim(model, 3, num_threads=2, persistent=persistent, current_derived=persistent)
    sim = BatchedSim(model, 3, num_threads=2, persistent=persistent, current_derived=persistent)
    for k in range(20):
        if k == 5:
            sim.qvel[1, 0] = np.nan
            assert sim.unstable().tolist() == [False, True, False]  # seen before any step
        ref.step(ctrl[k])
        sim.step(ctrl[k])
        assert np.isfinite(sim.qpos).all()  # MuJoCo reset env 1 instead of propagating NaN
    assert sim.unstable().tolist() == [False, True, False]
    assert sim.warning_counts()[1, mujoco.mjtWarning.mjWARN_BADQVEL] == 1
    np.testing.assert_array_equal(sim.get_state([0, 2]), ref.get_state([0, 2]))
    sim.qvel[2, 1] = 1e12  # beyond mjMAXVAL
    assert sim.unstable().tolist() == [False, True, True]
    sim.reset([1, 2])
    assert not sim.unstable().any()


@pytest.mark.parametrize("persistent", [True, False])
def test_engine_error_is_recorded_per_env(persistent):
    # a tiny arena: ten overlapping boxes overflow the collision stack, ten apart do not
    bodies = "".join(
        f'<body pos="{0.3 * i} 0 1"><freejoint/><geom type="box" size=".05 .05 .05"/></body>'
        for i in range(10)
    )
    floor = '<geom type="plane" size="5 5 .1"/>'
    model = mujoco.MjModel.from_xml_string(
        f'<mujoco><size memory="10K"/><worldbody>{floor}{bodies}</worldbody></mujoco>'
    )
    sim = BatchedSim(model, 3, num_threads=2, persistent=persistent, current_derived=persistent)
    sim.qpos.reshape(3, 10, 7)[1, :, 0] = 0.01 * np.arange(10)
    stuck = sim.get_state([1])
    sim.step()  # records instead of raising
    assert sim.unstable().tolist() == [False, True, False]
    assert "out of memory" in sim.error(1) and sim.error(0) == ""
    sim.step()  # the others go on
    np.testing.assert_allclose(sim.time, [0.004, 0.0, 0.004], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sim.get_state([1]), stuck)  # env 1 kept its state
    sim.reset([1])
    assert not sim.unstable().any() and sim.error(1) == ""
    strict = BatchedSim(model, 2, num_threads=1, raise_errors=True)
    strict.qpos.reshape(2, 10, 7)[0, :, 0] = 0.01 * np.arange(10)
    with pytest.raises(mujoco.batch.SimulationError):
        strict.step()


def test_bad_ctrl_shape_raises():
    model = arm_model()
    sim = BatchedSim(model, 4, num_threads=1)
    with pytest.raises(ValueError, match=r"ctrl .*\(4, 2\)"):
        sim.step(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="ctrl"):
        sim.step(np.zeros(2))
    with pytest.raises(ValueError, match="nstep"):
        sim.step(nstep=0)


def test_field_bound_late_is_valid_at_once():
    model = arm_model()
    sim = BatchedSim(model, 2, num_threads=1, bind=("qpos",))
    for u in controls(2, model.nu, 10):
        sim.step(u)
    cvel = sim.data("cvel")
    data = sim.get_data(0)  # mj_forward on a copy of env 0
    np.testing.assert_array_equal(cvel[0], data.cvel)
    assert np.abs(cvel).max() > 0
    np.testing.assert_array_equal(sim.xpos[1], sim.get_data(1).xpos)  # not in bind: bound on access


def test_nstep_equals_repeated_steps():
    model = arm_model()
    a = BatchedSim(model, 2, num_threads=2)
    b = BatchedSim(model, 2, num_threads=2)
    u = controls(2, model.nu, 1)[0]
    a.step(u, nstep=7)
    for _ in range(7):
        b.step(u)
    np.testing.assert_array_equal(a.get_state(), b.get_state())
    np.testing.assert_array_equal(a.xpos, b.xpos)


def test_per_env_gravity_and_single_env_views():
    model = box_model()
    sim = BatchedSim(model, 3, num_threads=2)
    gravity = np.array([0.0, 1.62, 9.81])  # m/s^2: none, Moon, Earth
    sim.expand("opt.gravity")[:, 2] = -gravity
    sim.qpos[:, 2] = 2.0
    sim.forward()
    nstep = 30
    sim.step(nstep=nstep)
    t = nstep * H
    np.testing.assert_allclose(sim.qpos[:, 2], 2.0 - gravity * t**2 / 2 - gravity * H * t / 2, atol=1e-9)
    # single-env views carry the env's parameters and state
    np.testing.assert_array_equal(sim.get_model(1).opt.gravity, [0.0, 0.0, -1.62])
    reused = sim.get_model(2, out=sim.get_model(0))
    np.testing.assert_array_equal(reused.opt.gravity, [0.0, 0.0, -9.81])
    data = sim.get_data(1)
    np.testing.assert_array_equal(data.qpos, sim.qpos[1])
    sim.forward()
    np.testing.assert_array_equal(data.xpos, sim.xpos[1])
    np.testing.assert_array_equal(data.qacc, sim.qacc[1])
