"""The robot: its description (names only), the compiled MuJoCo/MJX models and `RobotSpec`.

A `RobotDescription` names the parts of a small humanoid with 6-DoF legs: which joint plays
which role, the IMU site, the torso body, the feet, the standing keyframe. Everything else —
ids, sensor addresses, leg lengths, hip offsets, foot size, CoM height, mass, servo constants —
is read from the compiled model once, so another robot needs a new description and its MJCF,
never a code change (the paper's method is meant for "a wide range of humanoid robots").

Joint order everywhere in the project (targets, encoders, gains) is the description's role
order: left leg, right leg (each `LEG_ROLES`), left arm, right arm (each `ARM_ROLES`), head.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from pushrec_jax import jaxsetup

ASSETS = Path(__file__).resolve().parents[2] / "assets"

LEG_ROLES = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
ARM_ROLES = ("shoulder_pitch", "shoulder_roll", "elbow")
HEAD_ROLES = ("pan", "tilt")
N_LEG = len(LEG_ROLES)
# Axis each leg joint must turn about (in its body frame) for the analytic IK to hold.
_LEG_AXES = ((0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (1, 0, 0))


class RobotError(ValueError):
    """A model or description that pushrec_jax cannot use; the message says why in one line."""


@dataclasses.dataclass(frozen=True)
class RobotDescription:
    """Names only: what each part of the robot is called in its MJCF."""

    name: str
    mjcf: Path
    left_leg: tuple[str, ...]    # joint names in LEG_ROLES order
    right_leg: tuple[str, ...]
    left_arm: tuple[str, ...]    # joint names in ARM_ROLES order
    right_arm: tuple[str, ...]
    head: tuple[str, ...]        # joint names in HEAD_ROLES order
    torso_body: str
    imu_site: str
    push_site: str
    sole_sites: tuple[str, str]  # (left, right): under the ankle point, on the sole plane
    foot_geoms: tuple[str, str]  # (left, right): the only geoms that touch the floor
    gyro_sensor: str
    accel_sensor: str
    stand_key: str
    kp_numeric: str              # custom numeric holding the servo P gain (N*m/rad)

    @property
    def joints(self) -> tuple[str, ...]:
        return self.left_leg + self.right_leg + self.left_arm + self.right_arm + self.head


def _side(prefix: str, roles: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{prefix}_{r}" for r in roles)


DARWIN_HP = RobotDescription(
    name="darwin_hp",
    mjcf=ASSETS / "scene.xml",
    left_leg=_side("l", LEG_ROLES),
    right_leg=_side("r", LEG_ROLES),
    left_arm=_side("l", ARM_ROLES),
    right_arm=_side("r", ARM_ROLES),
    head=_side("head", HEAD_ROLES),
    torso_body="torso",
    imu_site="imu",
    push_site="torso_com",
    sole_sites=("l_sole", "r_sole"),
    foot_geoms=("l_foot", "r_foot"),
    gyro_sensor="gyro",
    accel_sensor="accel",
    stand_key="stand",
    kp_numeric="servo_kp",
)


class LegGeometry(NamedTuple):
    """Leg lengths and hip points read from the model, in metres, torso frame.

    hip_pos: (2, 3) the point where the three hip axes meet, left then right.
    """

    hip_pos: np.ndarray
    thigh_m: float
    shank_m: float
    ankle_to_sole_m: float


@dataclasses.dataclass(frozen=True, eq=False)
class RobotSpec:
    """Ids, addresses and geometry of one robot, looked up once from the compiled model."""

    description: RobotDescription
    joint_ids: np.ndarray      # (20,) in role order
    qpos_adr: np.ndarray       # (20,)
    dof_adr: np.ndarray        # (20,)
    actuator_ids: np.ndarray   # (20,) actuator driving each joint
    encoder_adr: np.ndarray    # (20,) sensordata address of each jointpos sensor
    gyro_adr: int
    accel_adr: int
    torso_body_id: int
    imu_site_id: int
    push_site_id: int
    sole_site_ids: np.ndarray  # (2,)
    foot_geom_ids: np.ndarray  # (2,)
    foot_body_ids: np.ndarray  # (2,) bodies of the foot geoms
    floor_geom_ids: np.ndarray  # (k,) the planes the feet stand on
    leg: LegGeometry
    foot_size_m: np.ndarray    # (2,) length, width of the foot geom
    foot_center_m: np.ndarray  # (2,) foot geom centre relative to the sole site, x, y
    q_stand: np.ndarray        # (20,) joint angles of the standing keyframe
    qpos_stand: np.ndarray     # (nq,) the whole standing keyframe
    joint_range: np.ndarray    # (20, 2) servo travel, rad
    servo_kp: float            # N*m/rad
    tau_max: np.ndarray        # (20,) N*m, from the actuators' ctrlrange
    total_mass_kg: float
    torso_mass_kg: float
    com_height_m: float        # standing CoM height above the soles
    com_xy_m: np.ndarray       # (2,) standing CoM in the torso frame (horizontal)
    leg_distal_mass_kg: np.ndarray  # (6,) mass of the leg below each joint (the joint's body on)
    torso_height_m: float      # standing torso-origin height above the soles
    standing_height_m: float   # standing top of the robot above the soles
    dt_s: float

    @property
    def n_joints(self) -> int:
        return len(self.joint_ids)

    def leg_slice(self, side: int) -> slice:
        """Joint indices of leg `side` (0 left, 1 right) in role order."""
        return slice(N_LEG * side, N_LEG * (side + 1))


def load_model(path: str | Path) -> mujoco.MjModel:
    """Compile an MJCF file; a missing or malformed file raises a one-line RobotError."""
    path = Path(path)
    if not path.is_file():
        raise RobotError(f"MJCF not found: {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:  # MuJoCo's parse / compile errors
        detail = " ".join(str(err).split())
        raise RobotError(f"cannot load MJCF {path}: {detail}") from None


def _ids(model, obj, names) -> tuple[list[int], list[str]]:
    ids, missing = [], []
    for n in names:
        i = mujoco.mj_name2id(model, obj, n)
        ids.append(i)
        if i < 0:
            missing.append(n)
    return ids, missing


def _check_names(model: mujoco.MjModel, desc: RobotDescription) -> None:
    """Raise one error listing every joint, site, body, geom, sensor, key that is missing."""
    ot = mujoco.mjtObj
    wanted = [
        ("joint", ot.mjOBJ_JOINT, desc.joints),
        ("body", ot.mjOBJ_BODY, (desc.torso_body,)),
        ("site", ot.mjOBJ_SITE, (desc.imu_site, desc.push_site) + tuple(desc.sole_sites)),
        ("geom", ot.mjOBJ_GEOM, tuple(desc.foot_geoms)),
        ("sensor", ot.mjOBJ_SENSOR, (desc.gyro_sensor, desc.accel_sensor)),
        ("keyframe", ot.mjOBJ_KEY, (desc.stand_key,)),
        ("numeric", ot.mjOBJ_NUMERIC, (desc.kp_numeric,)),
    ]
    missing = []
    for kind, obj, names in wanted:
        missing += [f"{kind} '{n}'" for n in _ids(model, obj, names)[1]]
    joint_ids = [i for i in _ids(model, ot.mjOBJ_JOINT, desc.joints)[0] if i >= 0]
    driven = {int(model.actuator_trnid[a, 0]) for a in range(model.nu)
              if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    encoded = {int(model.sensor_objid[s]) for s in range(model.nsensor)
               if model.sensor_type[s] == mujoco.mjtSensor.mjSENS_JOINTPOS}
    for j in joint_ids:
        name = model.joint(j).name
        if j not in driven:
            missing.append(f"actuator for joint '{name}'")
        if j not in encoded:
            missing.append(f"jointpos sensor for joint '{name}'")
    if missing:
        raise RobotError(f"{desc.name}: model lacks " + ", ".join(missing))


def _leg_geometry(model: mujoco.MjModel, desc: RobotDescription) -> LegGeometry:
    """Hip points and link lengths from the body tree; checks the analytic-IK layout."""
    problems, hips, lengths = [], [], []
    for leg, sole in zip((desc.left_leg, desc.right_leg), desc.sole_sites):
        bodies = [model.jnt_bodyid[model.joint(n).id] for n in leg]
        for n, b, axis in zip(leg, bodies, _LEG_AXES):
            j = model.joint(n).id
            if not np.allclose(model.body_quat[b], (1, 0, 0, 0)):
                problems.append(f"body of '{n}' is rotated")
            if not np.allclose(model.jnt_axis[j], axis) or np.any(model.jnt_pos[j] != 0):
                problems.append(f"joint '{n}' must turn about {axis} at its body origin")
        for k in (1, 2, 5):  # hip roll, hip pitch, ankle roll bodies sit on their parent joint
            if np.any(model.body_pos[bodies[k]] != 0):
                problems.append(f"joint '{leg[k]}' must share its parent joint's point")
        for k in (3, 4):     # knee and ankle bodies hang straight down their link
            if np.any(model.body_pos[bodies[k]][:2] != 0):
                problems.append(f"joint '{leg[k]}' must sit straight below its parent")
        hips.append(model.body_pos[bodies[0]].copy())
        sole_site = model.site(sole).id
        if model.site_bodyid[sole_site] != bodies[5]:
            problems.append(f"site '{sole}' must belong to the body of '{leg[5]}'")
        lengths.append((-model.body_pos[bodies[3]][2], -model.body_pos[bodies[4]][2],
                        -model.site_pos[sole_site][2]))
    if not np.allclose(lengths[0], lengths[1]):
        problems.append("left and right legs differ in length")
    if problems:
        raise RobotError(f"{desc.name}: leg layout unfit for analytic IK: " + "; ".join(problems))
    thigh, shank, sole = lengths[0]
    return LegGeometry(np.stack(hips), float(thigh), float(shank), float(sole))


def _top_z(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Highest point of any non-plane geom (corners of its local bounding box)."""
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    top = -np.inf
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        pts = data.geom_xpos[g] + (c + corners * h) @ data.geom_xmat[g].reshape(3, 3).T
        top = max(top, float(pts[:, 2].max()))
    return top


def build_spec(model: mujoco.MjModel, desc: RobotDescription = DARWIN_HP) -> RobotSpec:
    """Look up every id once and read the geometry of `desc` from the compiled `model`."""
    _check_names(model, desc)
    ot = mujoco.mjtObj
    joint_ids = np.array(_ids(model, ot.mjOBJ_JOINT, desc.joints)[0])
    act_of = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
    enc_of = {int(model.sensor_objid[s]): int(model.sensor_adr[s]) for s in range(model.nsensor)
              if model.sensor_type[s] == mujoco.mjtSensor.mjSENS_JOINTPOS}
    actuator_ids = np.array([act_of[j] for j in joint_ids])
    key = model.key(desc.stand_key).id
    qpos_adr = model.jnt_qposadr[joint_ids]

    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    torso = model.body(desc.torso_body).id
    soles = np.array([model.site(s).id for s in desc.sole_sites])
    feet = np.array([model.geom(g).id for g in desc.foot_geoms])
    floor_z = float(data.site_xpos[soles, 2].mean())
    foot_box = model.geom_aabb[feet[0], 3:]
    foot_center = model.geom_pos[feet[0]][:2] - model.site_pos[soles[0]][:2]

    return RobotSpec(
        description=desc,
        joint_ids=joint_ids,
        qpos_adr=qpos_adr,
        dof_adr=model.jnt_dofadr[joint_ids],
        actuator_ids=actuator_ids,
        encoder_adr=np.array([enc_of[j] for j in joint_ids]),
        gyro_adr=int(model.sensor_adr[model.sensor(desc.gyro_sensor).id]),
        accel_adr=int(model.sensor_adr[model.sensor(desc.accel_sensor).id]),
        torso_body_id=torso,
        imu_site_id=model.site(desc.imu_site).id,
        push_site_id=model.site(desc.push_site).id,
        sole_site_ids=soles,
        foot_geom_ids=feet,
        foot_body_ids=model.geom_bodyid[feet].copy(),
        floor_geom_ids=np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE),
        leg=_leg_geometry(model, desc),
        foot_size_m=2 * foot_box[:2],
        foot_center_m=foot_center,
        q_stand=model.key_qpos[key][qpos_adr].copy(),
        qpos_stand=model.key_qpos[key].copy(),
        joint_range=model.jnt_range[joint_ids].copy(),
        servo_kp=float(model.numeric(desc.kp_numeric).data[0]),
        tau_max=model.actuator_ctrlrange[actuator_ids, 1].copy(),
        total_mass_kg=float(model.body_subtreemass[torso]),
        torso_mass_kg=float(model.body_mass[torso]),
        com_height_m=float(data.subtree_com[torso, 2]) - floor_z,
        com_xy_m=(data.subtree_com[torso] - data.xpos[torso])[:2].copy(),
        leg_distal_mass_kg=model.body_subtreemass[model.jnt_bodyid[joint_ids[:N_LEG]]].copy(),
        torso_height_m=float(data.xpos[torso, 2]) - floor_z,
        standing_height_m=_top_z(model, data) - floor_z,
        dt_s=float(model.opt.timestep),
    )


@functools.cache
def mjx():
    """The `mujoco.mjx` module. Its import prints a note about the optional Warp backend to
    stdout, which would break `--json` output, so the import is done with stdout captured.
    Every MJX user comes through here, so this is also where the CPU linalg lowering that
    avoids XLA's thread-pool deadlock is installed (jaxsetup)."""

    jaxsetup.unbatch_lapack_on_cpu()
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx as module  # boundary: MJX prints to stdout on import
    return module


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A loaded robot: the MuJoCo C model, its `RobotSpec`, and (lazily) the MJX model."""

    model: mujoco.MjModel
    spec: RobotSpec

    @functools.cached_property
    def mjx_model(self):
        import jax  # boundary: MuJoCo C users of the robot load no JAX

        # Concrete arrays even when first asked for inside a trace: the cache outlives it.
        with jax.ensure_compile_time_eval():
            return mjx().put_model(self.model)


def load(desc: RobotDescription = DARWIN_HP, dt_s: float | None = None) -> Robot:
    """Load `desc`'s MJCF and build its spec; `dt_s` overrides the physics time step."""
    model = load_model(desc.mjcf)
    if dt_s is not None:
        model.opt.timestep = dt_s
    return Robot(model, build_spec(model, desc))
