"""The handover scene: robot + one object + a visual-only target marker + floor, lights, backdrop.

A scene is compiled once per object. Its keyframe `"grasp"` holds the object in the thrower's
(right) palm, both arms in a human-like ready pose, the thrower's fingers and thumb curled around
it (the keyframe's `ctrl` holds them there). It is found per object: the object is placed just clear of
the palm in each of its principal orientations, the fingers close and it settles for
`settle_time` seconds under gravity; the orientation in which it moved least is kept.

Geom groups: 0 robot, 1 object, 2 world (floor, backdrop), 4 the target marker. The head camera
renders groups 0-2 only, so the marker never enters the policy's images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from dydex.assets import robot_constants as C
from dydex.assets.objects import ObjectSpec, add_object_to_spec, get_object
from dydex.assets.robot import AGENT_SIDES, RobotSpec, build_robot, grip_targets, human_pose
from dydex.sim.contacts import add_contact_sensor, add_distance_sensor

TIMESTEP = 1.0 / 120.0
"""Physics step (seconds): 120 Hz, the paper's simulation rate."""

MARKER_GROUP = 4
OBJECT_RESTITUTION = 0.0
"""Nominal coefficient of restitution of the object's contacts."""
OBJECT_SOLMIX = 1000.0
"""The object's solref dominates the mix in every contact it is part of."""
CONTACT_TIMECONST = 0.02
"""Contact solref time constant (seconds), MuJoCo's default."""


def restitution_to_dampratio(restitution: np.ndarray | float) -> np.ndarray:
    """Damping ratio of MuJoCo's contact spring-damper (`solref[1]`) giving a restitution.

    A contact in MuJoCo is a mass-spring-damper with time constant `solref[0]` and damping
    ratio zeta = `solref[1]`. An underdamped impact leaves with e = exp(-pi zeta / sqrt(1 - zeta^2))
    of its approach speed; inverted: zeta = -ln e / sqrt(pi^2 + ln^2 e). e -> 0 gives zeta -> 1
    (critical damping, MuJoCo's default); e = 0.1 gives 0.59. Restitution is clipped to [1e-4, 0.99].
    """
    e = np.clip(np.asarray(restitution, dtype=float), 1e-4, 0.99)
    log_e = np.log(e)
    return -log_e / np.sqrt(np.pi**2 + log_e**2)


EXTERNAL_CAMERA_POS = (1.25, -0.85, 1.75)
EXTERNAL_CAMERA_TARGET = (0.30, 0.0, 1.18)


def _look_at(pos, target) -> list[float]:
    """Quaternion of a camera at `pos` looking at `target` with world z up (cameras look along -z)."""
    zaxis = np.asarray(pos, dtype=float) - np.asarray(target, dtype=float)
    zaxis /= np.linalg.norm(zaxis)
    xaxis = np.cross([0.0, 0.0, 1.0], zaxis)
    xaxis /= np.linalg.norm(xaxis)
    yaxis = np.cross(zaxis, xaxis)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([xaxis, yaxis, zaxis], axis=1).flatten())
    return quat.tolist()


@dataclass(frozen=True)
class SceneConfig:
    """Scene composition options."""

    timestep: float = TIMESTEP
    """Physics timestep in seconds."""
    settle_time: float = 1.5
    """Seconds the object settles in the thrower's palm when the grasp keyframe is built. With the
    object's rolling and torsional friction a long box creeps for longer than 0.5 s (the sugar box
    then moved 3.4 cm in the next second; after 1.5 s of settling, 0.4 cm)."""
    target: tuple[float, float, float] = (0.42, 0.17, 1.22)
    """Default catch point (world, metres): a little above and in front of the left palm."""
    floor_rgba: tuple[float, float, float, float] = (0.35, 0.37, 0.40, 1.0)
    """Floor colour (the checker texture modulates it)."""
    backdrop_distance: float = 2.2
    """Distance (metres, along +x) of the backdrop wall the head camera sees behind the workspace."""
    solver_iterations: int = 30
    """Constraint solver iterations (MuJoCo `opt.iterations`)."""
    object_condim: int = 6
    """Contact dimensionality of the object's contacts: 6 adds torsional and rolling friction, so a
    caught object neither spins nor rolls off a flat palm (3: sliding friction only)."""
    object_torsional_friction: float = 0.1
    """Torsional friction coefficient of the object's contacts, metres (used with condim >= 4)."""
    object_rolling_friction: float = 0.03
    """Rolling friction coefficient of the object's contacts, metres (used with condim 6)."""
    object_restitution: float = OBJECT_RESTITUTION
    """Nominal coefficient of restitution of the object's contacts (randomisation, when on, sets
    its own: `RandomizationConfig.restitution_base` plus the sampled offset)."""
    hand_friction: float = 2.0
    """Sliding friction of the palm, finger and thumb geoms (rubber-like pads)."""
    touch_tolerance: float = 0.001
    """Metres: a hand touches the object when MuJoCo reports a contact between them or their
    distance is below this (distance sensors; they measure only, the dynamics are unchanged). An
    object at rest in a hand that the action noise jiggles loses MuJoCo contact for single steps
    at 0.00-0.11 mm of separation; 0 counts MuJoCo contacts only."""

    def __post_init__(self) -> None:
        if not 0.0 < self.timestep <= 0.02:
            raise ValueError(f"SceneConfig.timestep must be in (0, 0.02] s, got {self.timestep}")
        if self.settle_time < 0.0:
            raise ValueError(f"SceneConfig.settle_time must be >= 0 s, got {self.settle_time}")
        if self.backdrop_distance <= 1.0:
            raise ValueError(f"SceneConfig.backdrop_distance must be > 1 m, got {self.backdrop_distance}")
        if self.solver_iterations < 1:
            raise ValueError(f"SceneConfig.solver_iterations must be >= 1, got {self.solver_iterations}")
        if not 0.0 <= self.object_restitution < 1.0:
            raise ValueError(
                f"SceneConfig.object_restitution must be in [0, 1), got {self.object_restitution}"
            )
        if self.object_condim not in (1, 3, 4, 6):
            raise ValueError(f"SceneConfig.object_condim must be one of 1, 3, 4, 6, got {self.object_condim}")
        for name in (
            "object_torsional_friction",
            "object_rolling_friction",
            "hand_friction",
            "touch_tolerance",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"SceneConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class Scene:
    """A compiled scene and the names in it."""

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    robot: RobotSpec
    obj: ObjectSpec
    config: SceneConfig = field(default_factory=SceneConfig)
    object_body: str = "object"
    object_joint: str = "object_joint"
    object_geom: str = "object_geom"
    target_body: str = "target"
    grasp_key: str = "grasp"

    @staticmethod
    def hand_object_sensor(agent: str) -> str:
        """Contact sensor: contacts between an agent's hand (palm, fingers, thumb) and the object."""
        return f"{agent}_hand_object"

    def hand_distance_sensors(self, agent: str) -> tuple[str, ...]:
        """Distance sensors, one per body of an agent's hand, to the object (none with
        `SceneConfig.touch_tolerance` 0)."""
        if self.config.touch_tolerance <= 0:
            return ()
        side = self.robot.sides[AGENT_SIDES[agent]]
        return tuple(_distance_sensor(agent, body) for body in side.hand_bodies)

    @staticmethod
    def arm_any_sensor(agent: str) -> str:
        """Contact sensor: all contacts of an agent's whole arm and hand, with anything."""
        return f"{agent}_arm_any"

    @staticmethod
    def arm_object_sensor(agent: str) -> str:
        """Contact sensor: contacts of an agent's whole arm and hand with the object."""
        return f"{agent}_arm_object"


def _distance_sensor(agent: str, body: str) -> str:
    """Name of the distance sensor from one body of an agent's hand to the object."""
    return f"{agent}_hand_object_distance_{body}"


def _add_world(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    spec.option.timestep = cfg.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.iterations = cfg.solver_iterations
    spec.option.ls_iterations = 10
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.quality.shadowsize = 0
    # No multisampling: on Mesa's llvmpipe 4x MSAA doubles the time per head-camera frame.
    spec.visual.quality.offsamples = 0
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]

    spec.add_texture(
        name="floor_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.42, 0.44, 0.47],
        rgb2=[0.30, 0.32, 0.35],
        width=256,
        height=256,
    )
    spec.add_material(name="floor_mat", texrepeat=[6, 6], reflectance=0.0).textures[
        mujoco.mjtTextureRole.mjTEXROLE_RGB
    ] = "floor_tex"
    spec.add_texture(
        name="backdrop_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.55, 0.62, 0.70],
        rgb2=[0.25, 0.28, 0.33],
        width=128,
        height=128,
    )
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.75, 0.80, 0.86],
        rgb2=[0.35, 0.38, 0.42],
        width=64,
        height=64,
    )
    spec.add_material(name="backdrop_mat").textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "backdrop_tex"

    world = spec.worldbody
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        material="floor_mat",
        rgba=list(cfg.floor_rgba),
        contype=C.COL_STATIC,
        conaffinity=C.COL_ARM | C.COL_HAND | C.COL_OBJECT,
        group=2,
    )
    world.add_geom(
        name="backdrop",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[cfg.backdrop_distance, 0.0, 1.5],
        size=[0.02, 3.0, 1.5],
        material="backdrop_mat",
        contype=0,
        conaffinity=0,
        group=2,
    )
    world.add_light(
        name="key", pos=[0.6, -0.6, 3.0], dir=[-0.2, 0.2, -1.0], diffuse=[0.6, 0.6, 0.6], castshadow=False
    )
    world.add_light(
        name="fill", pos=[-0.5, 0.8, 2.5], dir=[0.3, -0.3, -1.0], diffuse=[0.3, 0.3, 0.3], castshadow=False
    )
    world.add_camera(
        name="external",
        pos=list(EXTERNAL_CAMERA_POS),
        quat=_look_at(EXTERNAL_CAMERA_POS, EXTERNAL_CAMERA_TARGET),
        fovy=45,
    )


def _add_target(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    target = spec.worldbody.add_body(name="target", pos=list(cfg.target), mocap=True)
    target.add_geom(
        name="target_marker",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.015, 0, 0],
        rgba=[0.1, 0.9, 0.3, 0.6],
        contype=0,
        conaffinity=0,
        group=MARKER_GROUP,
    )


def _orientations(obj: ObjectSpec) -> list[np.ndarray]:
    """Candidate rotations (object frame -> hand frame) for resting the object in the palm.

    Each puts one principal axis along the palm normal (hand +x) and the longest remaining
    axis along the fingers (hand -z); the flattest pose comes first.
    """
    extents = obj.half_extents()
    candidates = []
    for up in np.argsort(extents, kind="stable"):
        rest = [i for i in np.argsort(extents, kind="stable") if i != up]
        mat = np.zeros((3, 3))
        mat[0, up] = 1.0  # hand x <- the object's axis along the palm normal
        mat[2, rest[-1]] = 1.0  # hand z <- its longest remaining axis
        mat[1] = np.cross(mat[2], mat[0])
        candidates.append(mat)
    return candidates


def _ready_pose(model: mujoco.MjModel, scene: Scene) -> tuple[mujoco.MjData, np.ndarray]:
    data = mujoco.MjData(model)
    pose = human_pose("right", "throw") | human_pose("left", "catch")
    for joint, value in pose.items():
        data.joint(joint).qpos[0] = value
    targets = pose | grip_targets(scene.robot.agent("thrower").side)
    ctrl = np.zeros(model.nu)
    for side in scene.robot.sides.values():
        for act in side.hand_actuators:
            ctrl[model.actuator(act).id] = targets[act]
    mujoco.mj_kinematics(model, data)
    return data, ctrl


def _settle(
    model: mujoco.MjModel, scene: Scene, rotation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Place the object just clear of the palm in `rotation`, let it settle.

    Returns (qpos, ctrl, how far the object moved relative to the palm in metres).
    """
    data, ctrl = _ready_pose(model, scene)
    thrower = scene.robot.agent("thrower")
    site = data.site(thrower.palm_site)
    hand_rot = site.xmat.reshape(3, 3).copy()  # columns: palm normal, across the palm, toward the wrist
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (hand_rot @ rotation).flatten())
    normal = hand_rot[:, 0]
    half_thickness = float((rotation @ scene.obj.half_extents())[0])
    obj_qpos = model.jnt_qposadr[model.joint(scene.object_joint).id]
    body_id = model.body(scene.object_body).id
    for clearance in np.arange(0.001, 0.1, 0.002):
        data.qpos[obj_qpos : obj_qpos + 3] = site.xpos + normal * (half_thickness + clearance)
        data.qpos[obj_qpos + 3 : obj_qpos + 7] = quat
        mujoco.mj_forward(model, data)
        contacts = data.contact[: data.ncon]
        if not any(body_id in (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]) for c in contacts):
            break
    start = data.qpos[obj_qpos : obj_qpos + 3] - site.xpos
    data.ctrl[:] = ctrl
    data.qvel[:] = 0.0
    for _ in range(int(round(scene.config.settle_time / model.opt.timestep))):
        mujoco.mj_step(model, data)
    moved = float(np.linalg.norm(data.qpos[obj_qpos : obj_qpos + 3] - site.xpos - start))
    return data.qpos.copy(), ctrl, moved


def _grasp_state(model: mujoco.MjModel, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The resting pose, among the candidate orientations, in which the object moves least."""
    settled = [_settle(model, scene, rotation) for rotation in _orientations(scene.obj)]
    qpos, ctrl, _ = min(settled, key=lambda s: s[2])
    return qpos, ctrl


def build_scene(obj: str | ObjectSpec = "cube", config: SceneConfig | None = None) -> Scene:
    """Compose and compile the scene for one object, with its `"grasp"` keyframe.

    Args:
        obj: a catalogue name or an `ObjectSpec`.
        config: scene options; defaults to `SceneConfig()`.
    """
    cfg = config or SceneConfig()
    obj_spec = get_object(obj) if isinstance(obj, str) else obj
    spec = mujoco.MjSpec()
    spec.modelname = f"dydex_handover_{obj_spec.name}"
    _add_world(spec, cfg)
    robot = build_robot(spec)
    _add_target(spec, cfg)
    add_object_to_spec(spec, obj_spec, pos=(0.4, -0.17, 1.3), name="object", condim=cfg.object_condim)
    geom = spec.geom("object_geom")
    geom.friction = [obj_spec.friction, cfg.object_torsional_friction, cfg.object_rolling_friction]
    for side in robot.sides.values():
        for body in side.hand_bodies:
            for hand_geom in spec.body(body).geoms:
                hand_geom.friction = [cfg.hand_friction, *hand_geom.friction[1:]]
    geom.solref = [CONTACT_TIMECONST, float(restitution_to_dampratio(cfg.object_restitution))]
    geom.solmix = OBJECT_SOLMIX
    # Batched contact queries. An arm's contacts with anything but the object are unintended
    # (self-collision, the other arm, the torso, the floor): arm_any - arm_object.
    for agent, side in AGENT_SIDES.items():
        add_contact_sensor(spec, Scene.hand_object_sensor(agent), subtree1=f"{side}_hand", body2="object")
        add_contact_sensor(spec, Scene.arm_any_sensor(agent), subtree1=f"{side}_upper_arm")
        add_contact_sensor(spec, Scene.arm_object_sensor(agent), subtree1=f"{side}_upper_arm", body2="object")
        if cfg.touch_tolerance > 0:
            for body in robot.sides[side].hand_bodies:
                name = _distance_sensor(agent, body)
                add_distance_sensor(spec, name, body1=body, body2="object", cutoff=cfg.touch_tolerance)
    model = spec.compile()
    scene = Scene(spec=spec, model=model, robot=robot, obj=obj_spec, config=cfg)

    qpos, ctrl = _grasp_state(model, scene)
    spec.add_key(name=scene.grasp_key, qpos=qpos.tolist(), ctrl=ctrl.tolist(), mpos=list(cfg.target))
    scene.model = spec.compile()
    return scene
