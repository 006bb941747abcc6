"""The robot: its description file, the compiled MuJoCo/MJX models and `RobotSpec`.

A robot is data: a folder `assets/robots/<name>/` (or anywhere) holding its MJCF and a
description file `robot.json` that names the parts of a small humanoid with 6-DoF legs:
which joint plays which role, the IMU site, the torso body, the feet, the standing keyframe
(`RobotDescription`). Everything else (ids, sensor addresses, each leg joint's anchor, axis
and sign, leg lengths, hip points, both feet, CoM height, mass, servo constants) is read
from the compiled model once, so another robot needs a description file and its MJCF,
never a code change (the paper's method is meant for "a wide range of humanoid robots").

`load("op3")`, `load("path/to/robot.json")` or `load("path/to/folder")`; `check(path)`
lists everything a model lacks for pushrec_jax (`python -m pushrec_jax.sim.robot check
PATH`).

Joint order everywhere in the project (targets, encoders, gains) is the description's role
order: left leg, right leg (each `LEG_ROLES`), left arm, right arm, head (any number of arm
and head joints, zero too; an arm's first two are its shoulder pitch and roll).

Leg angles. The walk and the sensors work in the leg frame of `kinematics.py`: each leg
joint turns about the torso's +z, +x or +y axis and is zero where the leg hangs straight.
A model's joints may turn about -y, or be zero with the thigh or shank slanted; `LegGeometry`
carries each leg joint's `sign` and `zero` so that leg angle = sign * joint angle + zero.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import sys
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax import jaxsetup

ASSETS = Path(__file__).resolve().parents[2] / "assets"
ROBOTS = ASSETS / "robots"
DEFAULT_ROBOT = "darwin_hp"
DESCRIPTION_FILE = "robot.json"

LEG_ROLES = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
ARM_ROLES = ("shoulder_pitch", "shoulder_roll", "elbow")
HEAD_ROLES = ("pan", "tilt")
N_LEG = len(LEG_ROLES)
# The axis (torso frame, at zero joint angles) each leg joint turns about in the leg frame;
# the model's may be the opposite one (its sign is then -1).
LEG_AXES = np.array([(0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (1, 0, 0)], float)
# How far a model may be from the analytic leg's layout: axes meeting at the hip and ankle
# points, the ankle in the hip's sagittal plane, the sole point below the ankle point.
LAYOUT_TOL_M = 1e-5
AXIS_TOL_RAD = 1e-4


class RobotError(ValueError):
    """A model or description that pushrec_jax cannot use; the message says why in one line."""


@dataclasses.dataclass(frozen=True)
class RobotDescription:
    """Names only: what each part of the robot is called in its MJCF (`robot.json`)."""

    name: str
    mjcf: Path
    left_leg: tuple[str, ...]    # joint names in LEG_ROLES order
    right_leg: tuple[str, ...]
    left_arm: tuple[str, ...]    # shoulder pitch, shoulder roll, then the rest (0..n)
    right_arm: tuple[str, ...]
    head: tuple[str, ...]        # 0..n joint names
    torso_body: str
    imu_site: str
    push_site: str
    sole_sites: tuple[str, str]  # (left, right): below the ankle point, on the sole plane
    foot_geoms: tuple[str, str]  # (left, right): the only geoms that touch the floor (boxes)
    gyro_sensor: str
    accel_sensor: str
    stand_key: str
    kp_numeric: str              # custom numeric holding the servo P gain (N*m/rad)
    # Optional (left, right): the shank geoms, which `load(leg_contacts=True)` lets touch
    # each other, as it does the feet (capsules or boxes: pairs MJX collides).
    shank_geoms: tuple[str, ...] = ()

    @property
    def joints(self) -> tuple[str, ...]:
        return self.left_leg + self.right_leg + self.left_arm + self.right_arm + self.head


_NAME_LISTS = {"left_leg": N_LEG, "right_leg": N_LEG, "left_arm": None, "right_arm": None,
               "head": None, "sole_sites": 2, "foot_geoms": 2, "shank_geoms": 2}
_OPTIONAL = ("shank_geoms",)
_NAMES = ("torso_body", "imu_site", "push_site", "gyro_sensor", "accel_sensor", "stand_key",
          "kp_numeric")


def read_description(path: str | Path) -> RobotDescription:
    """A `robot.json` (the fields of `RobotDescription`; `mjcf` relative to its folder);
    a missing, malformed or incomplete file raises a one-line RobotError naming it."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RobotError(f"robot description not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RobotError(f"{path}: not a readable robot description: "
                         f"{' '.join(str(err).split())}") from None
    if not isinstance(data, dict):
        raise RobotError(f"{path}: a robot description is a JSON object")
    fields = {f.name for f in dataclasses.fields(RobotDescription)}
    unknown = sorted(set(data) - fields)
    missing = sorted(fields - set(data) - set(_OPTIONAL))
    problems = [f"unknown key '{k}'" for k in unknown] + [f"missing key '{k}'" for k in missing]
    for key, n in _NAME_LISTS.items():
        if key in _OPTIONAL and key not in data:
            continue
        v = data.get(key, [])
        if not (isinstance(v, list) and all(isinstance(x, str) and x for x in v)) \
                or (n is not None and len(v) != n):
            problems.append(f"'{key}' must be a list of {n or 'any number of'} names")
    for key in _NAMES + ("name", "mjcf"):
        if key in data and not (isinstance(data[key], str) and data[key]):
            problems.append(f"'{key}' must be a non-empty string")
    if problems:
        raise RobotError(f"{path}: " + "; ".join(problems))
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    kw["mjcf"] = (path.parent / data["mjcf"]).resolve()
    return RobotDescription(**kw)


def robot_names() -> tuple[str, ...]:
    """The robots shipped in `assets/robots/` (each a folder with a `robot.json`)."""
    return tuple(sorted(p.parent.name for p in ROBOTS.glob(f"*/{DESCRIPTION_FILE}")))


def description_path(robot: str | Path) -> Path:
    """The `robot.json` of `robot`: a shipped robot's name, a folder holding a
    `robot.json`, or the file itself; anything else raises a one-line RobotError."""
    text = str(robot)
    if text in robot_names():
        return ROBOTS / text / DESCRIPTION_FILE
    path = Path(text)
    if path.is_dir():
        path = path / DESCRIPTION_FILE
    if path.suffix == ".json" and path.is_file():
        return path
    raise RobotError(f"unknown robot {text!r}: not one of {', '.join(robot_names())} nor a "
                     f"folder or file with a {DESCRIPTION_FILE}")


def description(robot: "str | Path | RobotDescription" = DEFAULT_ROBOT) -> RobotDescription:
    """`robot`'s description: a `RobotDescription` as it is, else read from its file."""
    if isinstance(robot, RobotDescription):
        return robot
    return read_description(description_path(robot))


DARWIN_HP = read_description(ROBOTS / DEFAULT_ROBOT / DESCRIPTION_FILE)


class LegGeometry(NamedTuple):
    """The legs read from the compiled model, in metres and radians, torso frame.

    hip_pos: (2, 3) the point where the three hip axes meet, left then right.
    sign, zero: (2, 6) leg angle = sign * joint angle + zero (module docstring).
    """

    hip_pos: np.ndarray
    thigh_m: float
    shank_m: float
    ankle_to_sole_m: float
    sign: np.ndarray
    zero: np.ndarray


class FootGeometry(NamedTuple):
    """Each foot's sole box, from its sole point in the foot frame (m), left then right."""

    size_m: np.ndarray     # (2, 2) length, width
    center_m: np.ndarray   # (2, 2) box centre from the sole point, x, y


class MassModel(NamedTuple):
    """The robot's mass over the leg chain of `kinematics` (the state estimate's CoM), kg and
    m, torso frame.

    upper_kg, upper_com_m (3,): the torso, arms and head, rigid at the standing pose.
    leg_kg (2, 6), leg_com_m (2, 6, 3): per leg, the mass that turns with each joint's
    segment (the joint's body and the bodies welded to it) and its CoM in that segment's
    frame: the rotation after that joint, from the hip point (hip yaw, roll, pitch), the
    knee point (knee) or the ankle point (ankle pitch, roll).
    """

    upper_kg: float
    upper_com_m: np.ndarray
    leg_kg: np.ndarray
    leg_com_m: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class RobotSpec:
    """Ids, addresses and geometry of one robot, looked up once from the compiled model."""

    description: RobotDescription
    joint_ids: np.ndarray      # (n,) in role order
    qpos_adr: np.ndarray       # (n,)
    dof_adr: np.ndarray        # (n,)
    actuator_ids: np.ndarray   # (n,) actuator driving each joint
    encoder_adr: np.ndarray    # (n,) sensordata address of each jointpos sensor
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
    feet: FootGeometry
    mass: MassModel
    arm_offset_axes: np.ndarray  # (n - 12, 2): how the hip strategy's arm offset (pitch,
                                 # roll outward) moves each arm and head joint
    q_stand: np.ndarray        # (n,) joint angles of the standing keyframe
    qpos_stand: np.ndarray     # (nq,) the whole standing keyframe
    joint_range: np.ndarray    # (n, 2) servo travel, rad
    servo_kp: float            # N*m/rad
    tau_max: np.ndarray        # (n,) N*m, from the actuators' ctrlrange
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

    @property
    def foot_size_m(self) -> np.ndarray:
        """(2,) length, width of the left foot's sole box."""
        return self.feet.size_m[0]

    @property
    def leg_length_m(self) -> float:
        """Thigh + shank: the length the walk's defaults scale with."""
        return self.leg.thigh_m + self.leg.shank_m

    @property
    def scale(self) -> config_lib.Scale:
        """This robot's size relative to DARwIn-HP's, which the defaults scale by
        (`config.resolved`)."""
        return config_lib.Scale.of(self.leg_length_m, self.com_height_m, *self.feet.size_m[0])

    def leg_slice(self, side: int) -> slice:
        """Joint indices of leg `side` (0 left, 1 right) in role order."""
        return slice(N_LEG * side, N_LEG * (side + 1))


# The leg contacts' condim: 1, frictionless (the feet and shanks slide off each other),
# one constraint row a contact where condim 3 takes four under the pyramidal cone.
LEG_CONTACT_CONDIM = 1


def load_model(path: str | Path, pairs: tuple[tuple[str, str], ...] = ()) -> mujoco.MjModel:
    """Compile an MJCF file, with a contact pair (`LEG_CONTACT_CONDIM`) added for each
    (geom, geom) of `pairs`; a missing or malformed file raises a one-line RobotError."""
    path = Path(path)
    if not path.is_file():
        raise RobotError(f"MJCF not found: {path}")
    try:
        if not pairs:
            return mujoco.MjModel.from_xml_path(str(path))
        spec = mujoco.MjSpec.from_file(str(path))
        for a, b in pairs:
            spec.add_pair(name=f"{a}__{b}", geomname1=a, geomname2=b,
                          condim=LEG_CONTACT_CONDIM)
        return spec.compile()
    except ValueError as err:  # MuJoCo's parse / compile errors
        detail = " ".join(str(err).split())
        raise RobotError(f"cannot load MJCF {path}: {detail}") from None


def leg_contact_pairs(desc: RobotDescription) -> tuple[tuple[str, str], ...]:
    """The pairs `load(leg_contacts=True)` adds: foot with foot, shank with shank."""
    if len(desc.shank_geoms) != 2:
        raise RobotError(f"robot {desc.name!r}: sim.leg_contacts needs 'shank_geoms' (left, "
                         f"right) in its {DESCRIPTION_FILE}")
    return (tuple(desc.foot_geoms), tuple(desc.shank_geoms))


def _ids(model, obj, names) -> tuple[list[int], list[str]]:
    ids, missing = [], []
    for n in names:
        i = mujoco.mj_name2id(model, obj, n)
        ids.append(i)
        if i < 0:
            missing.append(n)
    return ids, missing


def _missing_names(model: mujoco.MjModel, desc: RobotDescription) -> list[str]:
    """Every joint, site, body, geom, sensor, key and numeric the description names that
    the model lacks."""
    ot = mujoco.mjtObj
    wanted = [
        ("joint", ot.mjOBJ_JOINT, desc.joints),
        ("body", ot.mjOBJ_BODY, (desc.torso_body,)),
        ("site", ot.mjOBJ_SITE, (desc.imu_site, desc.push_site) + tuple(desc.sole_sites)),
        ("geom", ot.mjOBJ_GEOM, tuple(desc.foot_geoms) + tuple(desc.shank_geoms)),
        ("sensor", ot.mjOBJ_SENSOR, (desc.gyro_sensor, desc.accel_sensor)),
        ("keyframe", ot.mjOBJ_KEY, (desc.stand_key,)),
        ("numeric", ot.mjOBJ_NUMERIC, (desc.kp_numeric,)),
    ]
    missing = []
    for kind, obj, names in wanted:
        missing += [f"{kind} '{n}' missing" for n in _ids(model, obj, names)[1]]
    if len(set(desc.joints)) != len(desc.joints):
        missing.append("a joint named twice in the description")
    return missing


def _is_torque_motor(model: mujoco.MjModel, a: int) -> bool:
    """A plain torque motor: ctrl is the joint torque (gear 1, gain 1, no bias, no dynamics)."""
    return (model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
            and model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
            and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
            and model.actuator_gainprm[a, 0] == 1.0 and model.actuator_gear[a, 0] == 1.0
            and not np.any(model.actuator_gear[a, 1:]))


def _contract_problems(model: mujoco.MjModel, desc: RobotDescription) -> list[str]:
    """Every item of the MJCF contract (docs/GUIDE.md, bring your own robot) the model
    breaks for `desc`, one line each; [] when it holds."""
    problems = _missing_names(model, desc)
    ot = mujoco.mjtObj
    joint_ids = [i for i in _ids(model, ot.mjOBJ_JOINT, desc.joints)[0] if i >= 0]
    actuators: dict[int, list[int]] = {}
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            actuators.setdefault(int(model.actuator_trnid[a, 0]), []).append(a)
    encoded = {int(model.sensor_objid[s]) for s in range(model.nsensor)
               if model.sensor_type[s] == mujoco.mjtSensor.mjSENS_JOINTPOS}
    for j in joint_ids:
        name = model.joint(j).name
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            problems.append(f"joint '{name}' is not a hinge")
        lo, hi = model.jnt_range[j]
        if not lo < hi:
            problems.append(f"joint '{name}' has no range (give the servo's travel)")
        acts = actuators.get(j, [])
        if not acts:
            problems.append(f"no actuator for joint '{name}'")
        elif len(acts) > 1:
            problems.append(f"joint '{name}' has {len(acts)} actuators")
        else:
            a = acts[0]
            if not _is_torque_motor(model, a):
                problems.append(f"actuator '{model.actuator(a).name}' of joint '{name}' is not a "
                                f"torque motor (<motor> with gear 1)")
            c_lo, c_hi = model.actuator_ctrlrange[a]
            if not (model.actuator_ctrllimited[a] and c_lo < 0 < c_hi):
                problems.append(f"actuator '{model.actuator(a).name}' needs a ctrlrange "
                                f"-stall..stall (N*m)")
        if j not in encoded:
            problems.append(f"no jointpos sensor for joint '{name}'")
    kinds = ((desc.gyro_sensor, mujoco.mjtSensor.mjSENS_GYRO, "gyro"),
             (desc.accel_sensor, mujoco.mjtSensor.mjSENS_ACCELEROMETER, "accelerometer"))
    imu = mujoco.mj_name2id(model, ot.mjOBJ_SITE, desc.imu_site)
    for name, typ, word in kinds:
        s = mujoco.mj_name2id(model, ot.mjOBJ_SENSOR, name)
        if s >= 0 and (model.sensor_type[s] != typ or model.sensor_objid[s] != imu):
            problems.append(f"sensor '{name}' must be a {word} at site '{desc.imu_site}'")
    torso = mujoco.mj_name2id(model, ot.mjOBJ_BODY, desc.torso_body)
    if torso >= 0:
        free = [j for j in range(model.njnt) if model.jnt_bodyid[j] == torso
                and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if not free:
            problems.append(f"body '{desc.torso_body}' has no free joint")
    for g in desc.foot_geoms:
        i = mujoco.mj_name2id(model, ot.mjOBJ_GEOM, g)
        if i >= 0 and model.geom_type[i] != mujoco.mjtGeom.mjGEOM_BOX:
            problems.append(f"foot geom '{g}' must be a box")
    k = mujoco.mj_name2id(model, ot.mjOBJ_NUMERIC, desc.kp_numeric)
    if k >= 0 and not (model.numeric_size[k] >= 1
                       and model.numeric_data[model.numeric_adr[k]] > 0):
        problems.append(f"numeric '{desc.kp_numeric}' must hold the servo P gain (> 0)")
    if not problems:
        problems += _leg_geometry(model, desc)[1]
    return problems


def _zero_pose(model: mujoco.MjModel, desc: RobotDescription) -> mujoco.MjData:
    """Kinematics with the torso at the origin, unrotated, and every named joint at 0: the
    world frame is then the torso frame at zero joint angles."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    torso = model.body(desc.torso_body).id
    root = model.jnt_qposadr[model.body_jntadr[torso]]
    data.qpos[root:root + 7] = (0, 0, 0, 1, 0, 0, 0)
    for n in desc.joints:
        data.qpos[model.jnt_qposadr[model.joint(n).id]] = 0.0
    mujoco.mj_kinematics(model, data)
    return data


def _nm(x):
    return np.round(x, 9)


def _sagittal(v) -> tuple[float, float]:
    """Length and slant (rad, about +y from straight down) of a link's x-z vector."""
    v = _nm(v)
    return float(_nm(np.hypot(v[0], v[2]))), float(np.arctan2(-v[0], -v[2]))


def _mm(x: float) -> str:
    return f"{1000 * x:.2f} mm"


def _leg_geometry(model: mujoco.MjModel, desc: RobotDescription
                  ) -> tuple[LegGeometry | None, list[str]]:
    """Hip points, link lengths, signs and zeros of both legs from the compiled model, and
    every way the model breaks what the analytic IK needs (`kinematics.py`): each joint's
    axis along its leg-frame axis (either sign), the hip yaw, roll and pitch axes meeting at
    one point and the ankle pitch and roll axes at another, the ankle point in the hip's
    sagittal plane, the sole site straight below the ankle point, the foot box level and
    its bottom on the sole plane, both legs alike."""
    d = _zero_pose(model, desc)
    problems, hips, lengths, signs, zeros = [], [], [], [], []
    for leg, sole, foot in zip((desc.left_leg, desc.right_leg), desc.sole_sites,
                               desc.foot_geoms):
        ids = [model.joint(n).id for n in leg]
        anchor, axis = d.xanchor[ids], d.xaxis[ids]
        sign = np.sign(np.sum(axis * LEG_AXES, axis=1))
        for n, a, want, s in zip(leg, axis, LEG_AXES, sign):
            off = float(np.arccos(np.clip(abs(a @ want), -1.0, 1.0)))
            if off > AXIS_TOL_RAD:
                problems.append(f"joint '{n}' turns {np.degrees(off):.2f} deg off the torso's "
                                f"{'xyz'[int(np.argmax(want))]} axis at zero")
        # Lines: yaw x = a0.x, y = a0.y; roll y = a1.y, z = a1.z; pitch x = a2.x, z = a2.z.
        a0, a1, a2, a3, a4, a5 = anchor
        for (i, j, miss) in ((0, 1, a0[1] - a1[1]), (0, 2, a0[0] - a2[0]),
                             (1, 2, a1[2] - a2[2]), (4, 5, a4[2] - a5[2])):
            if abs(miss) > LAYOUT_TOL_M:
                problems.append(f"axes of '{leg[i]}' and '{leg[j]}' miss each other by "
                                f"{_mm(abs(miss))}")
        # Rounded to a nanometre: the model's decimal lengths come back exactly.
        hip = _nm(np.array([a0[0], a0[1], a1[2]]))
        ankle = _nm(np.array([a4[0], a5[1], a4[2]]))
        a3 = _nm(a3)
        if abs(ankle[1] - hip[1]) > LAYOUT_TOL_M:
            problems.append(f"the ankle point of '{leg[4]}' is {_mm(abs(ankle[1] - hip[1]))} "
                            f"beside the hip point of '{leg[0]}' at zero (the leg must hang "
                            f"in the hip's sagittal plane)")
        thigh, beta1 = _sagittal(a3 - hip)
        shank, beta2 = _sagittal(ankle - a3)
        s = model.site(sole).id
        to_sole = _nm(_nm(d.site_xpos[s]) - ankle)
        if np.hypot(*to_sole[:2]) > LAYOUT_TOL_M or to_sole[2] >= 0:
            problems.append(f"site '{sole}' is {_mm(float(np.hypot(*to_sole[:2])))} off the "
                            f"vertical below the ankle point of '{leg[4]}'")
        if model.site_bodyid[s] != model.jnt_bodyid[ids[5]]:
            problems.append(f"site '{sole}' must belong to the body of '{leg[5]}'")
        g = model.geom(foot).id
        if model.geom_bodyid[g] != model.jnt_bodyid[ids[5]]:
            problems.append(f"foot geom '{foot}' must belong to the body of '{leg[5]}'")
        if not np.allclose(np.abs(d.geom_xmat[g].reshape(3, 3)), np.eye(3), atol=AXIS_TOL_RAD):
            problems.append(f"foot geom '{foot}' is not level and aligned with the torso at zero")
        bottom = d.geom_xpos[g, 2] - model.geom_size[g, 2]
        if abs(bottom - d.site_xpos[s, 2]) > LAYOUT_TOL_M:
            problems.append(f"site '{sole}' is {_mm(abs(bottom - d.site_xpos[s, 2]))} off the "
                            f"bottom of foot geom '{foot}'")
        hips.append(hip)
        lengths.append((thigh, shank, float(-to_sole[2])))
        signs.append(sign)
        zeros.append([0.0, 0.0, beta1, beta2 - beta1, -beta2, 0.0])
    if not np.allclose(lengths[0], lengths[1], atol=LAYOUT_TOL_M):
        problems.append("left and right legs differ in length")
    if problems:
        return None, problems
    thigh, shank, sole = lengths[0]
    return LegGeometry(np.stack(hips), thigh, shank, sole, np.array(signs),
                       np.array(zeros) + 0.0), []


def _mass_model(model: mujoco.MjModel, desc: RobotDescription, leg: LegGeometry,
                key: int) -> MassModel:
    """Each body's mass on the segment it turns with (`MassModel`): the legs straight (every
    leg angle 0, where each segment's frame is the torso's), the arms and head at the
    standing keyframe, the torso at the origin."""
    d = mujoco.MjData(model)
    d.qpos[:] = model.key_qpos[key]
    torso = model.body(desc.torso_body).id
    root = model.jnt_qposadr[model.body_jntadr[torso]]
    d.qpos[root:root + 7] = (0, 0, 0, 1, 0, 0, 0)
    seg_of = {}
    for side, names in enumerate((desc.left_leg, desc.right_leg)):
        for role, n in enumerate(names):
            j = model.joint(n).id
            d.qpos[model.jnt_qposadr[j]] = -leg.zero[side, role] * leg.sign[side, role]
            body = int(model.jnt_bodyid[j])
            seg_of[body] = max(seg_of.get(body, (side, role)), (side, role))
    mujoco.mj_kinematics(model, d)
    hip = leg.hip_pos
    origin = np.stack([hip, hip, hip, hip - [0, 0, leg.thigh_m],
                       hip - [0, 0, leg.thigh_m + leg.shank_m],
                       hip - [0, 0, leg.thigh_m + leg.shank_m]], 1)        # (2, 6, 3)
    leg_kg, leg_mom = np.zeros((2, N_LEG)), np.zeros((2, N_LEG, 3))
    up_kg, up_mom = 0.0, np.zeros(3)
    for b in range(1, model.nbody):
        if model.body_rootid[b] != model.body_rootid[torso] or model.body_mass[b] == 0:
            continue
        x = b
        while x not in seg_of and x not in (torso, 0):
            x = int(model.body_parentid[x])
        m, p = float(model.body_mass[b]), d.xipos[b]
        if x in seg_of:
            side, role = seg_of[x]
            leg_kg[side, role] += m
            leg_mom[side, role] += m * (p - origin[side, role])
        else:
            up_kg, up_mom = up_kg + m, up_mom + m * p
    com = np.divide(leg_mom, leg_kg[..., None], out=np.zeros_like(leg_mom),
                    where=leg_kg[..., None] > 0)
    return MassModel(up_kg, up_mom / up_kg, leg_kg, _nm(com))


def _feet(model: mujoco.MjModel, desc: RobotDescription) -> FootGeometry:
    """Both sole boxes from their sole points, in the torso frame at zero joint angles."""
    d = _zero_pose(model, desc)
    feet = [model.geom(g).id for g in desc.foot_geoms]
    soles = [model.site(s).id for s in desc.sole_sites]
    return FootGeometry(2 * model.geom_size[feet, :2].copy(),
                        _nm(_nm(d.geom_xpos[feet, :2]) - _nm(d.site_xpos[soles, :2])))


def _arm_offset_axes(model: mujoco.MjModel, desc: RobotDescription) -> np.ndarray:
    """(arms + head, 2): each upper-body joint's share of the hip strategy's arm offset
    (pitch, roll): the shoulder pitch joints turn forward together, the shoulder rolls
    outward, by their axes' signs at zero; the other joints do not move."""
    d = _zero_pose(model, desc)
    upper = desc.left_arm + desc.right_arm + desc.head
    m = np.zeros((len(upper), 2))
    for arm, out, first in ((desc.left_arm, 1.0, 0), (desc.right_arm, -1.0, len(desc.left_arm))):
        if len(arm) >= 1:
            m[first, 0] = np.sign(d.xaxis[model.joint(arm[0]).id] @ (0, 1, 0))
        if len(arm) >= 2:
            m[first + 1, 1] = out * np.sign(d.xaxis[model.joint(arm[1]).id] @ (1, 0, 0))
    return m


def check(robot: "str | Path | RobotDescription" = DEFAULT_ROBOT) -> list[str]:
    """Every way `robot` (a name, a description file or folder, a description) breaks the
    MJCF contract, one line each; [] when pushrec_jax can use it."""
    try:
        desc = description(robot)
        model = load_model(desc.mjcf)
    except RobotError as err:
        return [str(err)]
    return _contract_problems(model, desc)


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
    """Look up every id once and read the geometry of `desc` from the compiled `model`;
    a model that breaks the contract raises one RobotError listing every problem."""
    problems = _contract_problems(model, desc)
    if problems:
        raise RobotError(f"{desc.name} ({Path(desc.mjcf).name}): " + "; ".join(problems))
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
    leg, _ = _leg_geometry(model, desc)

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
        leg=leg,
        feet=_feet(model, desc),
        mass=_mass_model(model, desc, leg, key),
        arm_offset_axes=_arm_offset_axes(model, desc),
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
    leg_contacts: bool = False   # the feet touch each other, and the shanks (`load`)

    @functools.cached_property
    def mjx_model(self):
        import jax  # boundary: MuJoCo C users of the robot load no JAX

        # Concrete arrays even when first asked for inside a trace: the cache outlives it.
        # On this process's first device: MJX's default, jax.devices()[0], is process 0's
        # in a distributed run (learn/distributed.py).
        with jax.ensure_compile_time_eval():
            return mjx().put_model(self.model, device=jax.local_devices()[0])


def load(robot: "str | Path | RobotDescription" = DEFAULT_ROBOT,
         dt_s: float | None = None, leg_contacts: bool = False) -> Robot:
    """Load `robot` (a shipped robot's name, a `robot.json` or its folder, or a
    description) and build its spec; `dt_s` overrides the physics time step. With
    `leg_contacts` (`sim.leg_contacts`) the feet collide with each other and so do the
    shanks (`leg_contact_pairs`); otherwise only the feet touch anything, the floor."""
    desc = description(robot)
    model = load_model(desc.mjcf, leg_contact_pairs(desc) if leg_contacts else ())
    if dt_s is not None:
        model.opt.timestep = dt_s
    return Robot(model, build_spec(model, desc), bool(leg_contacts))


def check_leg_contacts(robot: Robot, leg_contacts: bool) -> None:
    """A robot handed to an env or a MuJoCo C loop must have the contacts its config asks
    for (`sim.leg_contacts`): a one-line ValueError if not."""
    if robot.leg_contacts != bool(leg_contacts):
        raise ValueError(f"the robot was loaded with leg_contacts={robot.leg_contacts}, its "
                         f"config has sim.leg_contacts={bool(leg_contacts)}: load it with "
                         f"robot.load(..., leg_contacts=cfg.sim.leg_contacts)")


def main(argv: list[str] | None = None) -> int:
    """`python -m pushrec_jax.sim.robot check ROBOT...`: every contract problem of each
    robot (a name, a folder or a `robot.json`), one per line; exit 1 if any."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2 or argv[0] != "check":
        print("usage: python -m pushrec_jax.sim.robot check ROBOT [ROBOT...]  "
              f"(ROBOT: {', '.join(robot_names())}, a folder or a {DESCRIPTION_FILE})",
              file=sys.stderr)
        return 2
    bad = 0
    for name in argv[1:]:
        problems = check(name)
        if problems:
            bad += 1
            print(f"{name}: {len(problems)} problem(s)")
            for line in problems:
                print(f"  - {line}")
        else:
            spec = load(name).spec
            print(f"{name}: ok ({spec.n_joints} joints, {spec.total_mass_kg:.2f} kg, legs "
                  f"{spec.leg.thigh_m * 1000:.1f} + {spec.leg.shank_m * 1000:.1f} mm, CoM "
                  f"{spec.com_height_m * 1000:.0f} mm, feet {spec.foot_size_m[0] * 1000:.0f} x "
                  f"{spec.foot_size_m[1] * 1000:.0f} mm)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
