"""The robot `.npz`: the trained high-level table and everything the robot needs with it.

Flat named arrays, no pickle (`allow_pickle=False` on load). One file holds:

| key | what |
| --- | --- |
| `schema_version` | int, `SCHEMA_VERSION` |
| `policy_kind` | `"table"` (the paper's high level) or `"mlp"` (PPO, `train_ppo.py`) |
| `robot_name`, `robot_mjcf_sha256` | the robot it was trained for and a hash of its MJCF |
| `table_deadband`, `table_gain`, `table_punch`, `table_saturation` | float32, `policy.shape(spec)` |
| `table_imu_edges`, `table_gyro_edges`, `table_foot_edges` | float64 bin edges (rad, rad/s, rad) |
| `table_use_ws`, `table_use_ps_hip`, `table_use_ps_step` | bool: which phases index the table |
| `mlp_obs_mean`, `mlp_obs_std` | (`mlp` only) float32 (13,): the observation normaliser |
| `mlp_n_layers`, `mlp_w{i}`, `mlp_b{i}` | (`mlp` only) float32 kernels (in, out) and biases; SiLU between layers, tanh on the first 6 outputs (`mlp.py`); θ_target and x_capture then pass `recovery_json`'s `mlp_deadband` (`env.trigger_deadband`) |
| `recovery_limits` | float32 (3,): p_aux max (m), θ_target max (rad), x_capture max (m) |
| `recovery_json` | the low-level controllers' constants (`RecoveryConfig`) as JSON |
| `walk_json`, `walk_tau_s`, `walk_com_height_m`, `walk_t_step_s` | the walk the table was trained on |
| `sensors_json` | the IMU filter and the sensor model |
| `leg_hip_pos`, `leg_lengths` | float64 (2, 3) hip points (torso frame) and (3,) thigh, shank, ankle-to-sole, m: θ_foot's FK |
| `leg_joint_sign`, `leg_joint_zero` | float64 (2, 6): leg angle = sign × joint angle + zero, per leg joint (`robot.LegGeometry`) |
| `com_upper_kg`, `com_upper_com_m`, `com_leg_kg`, `com_leg_com_m` | float64 (), (3,), (2, 6), (2, 6, 3): the mass over the leg chain (`robot.MassModel`): the state estimate's CoM |
| `step_capture_reach_m`, `step_capture_t_step_s`, `step_foot_edges_m` | float64 (3,), (), (2, 4): the capture step's reach (the largest step along x, the least and largest width), its duration and each sole box (heel x, toe x, right y, left y) from its sole point (`recovery.StepGeometry`, for `step_mode` "state") |
| `control_hz`, `dt_s` | control rate and physics step of training |
| `bounds_gyro_rad_s`, `bounds_accel_m_s2` | float64 (3,): per axis, the largest magnitude of a reading the runtime believes (`reading_bounds`) |
| `bounds_encoder_rad` | float64 (12, 2): lowest and highest leg-joint reading believed, role order (the MJCF's range widened by `ENCODER_MARGIN_RAD`) |
| `config_json` | the whole training `Config` as JSON |

The `table_*` fields belong to `policy_kind` "table", the `mlp_*` fields to "mlp"; the rest
is common. `save` writes through a temporary file and renames it, so an existing export is
never left half-written. `load` checks every field and raises `ExportError` with one line
naming it.

Versions (`SCHEMAS`; `save` writes the last, `load` reads each of them):

| version | adds |
| --- | --- |
| 1 | the fields above but the leg geometry and the MLP; `recovery_json` with the hip's and the swing leg's constants |
| 2 | `leg_hip_pos`, `leg_lengths` |
| 3 | `policy_kind` "mlp" and its `mlp_*` fields |
| 4 | `recovery_json`'s `mlp_deadband` |
| 5 | `recovery_json`'s `step_add_axis` |
| 6 | `bounds_gyro_rad_s`, `bounds_accel_m_s2`, `bounds_encoder_rad`: the readings' physical bounds |
| 7 | `leg_joint_sign`, `leg_joint_zero`: the leg joints' axis signs and zeros (a robot whose joints turn about -y) |
| 8 | `com_upper_kg`, `com_upper_com_m`, `com_leg_kg`, `com_leg_com_m`: the mass model of the state estimate (`estimate.py`) |
| 9 | `recovery_json`'s `step_mode`, `xi_gain`, `xi_reference`, `xi_reaim`, `xi_reaim_until`, `capture_steps_max`, `capture_t_min_share`; `step_capture_reach_m`, `step_capture_t_step_s`, `step_foot_edges_m`: what the state step mode needs of the walk (`recovery.StepGeometry`) |

A file before version 8 has no mass model (`Export.mass` None): the runtime then gives no
state estimate. A file before version 9 has no step geometry (`Export.step` None) and steps
in the table mode.

A file before version 6 reads with `DEFAULT_BOUNDS`: the gyro's and the accelerometer's
full scale (`GYRO_FULL_SCALE_RAD_S`, `ACCEL_FULL_SCALE_M_S2`) and, for want of the MJCF's
ranges, ±π on every leg joint (a joint encoder reads one turn).

A field a file's version lacks takes its default (`ARRAY_DEFAULTS`, `RECOVERY_DEFAULTS`,
`DEFAULT_BOUNDS`);
another version number is refused, naming it. The JSON sections other than
`recovery_json`'s keys above are the training config's (`config.from_dict` gives a key a
section lacks its default).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax.config import TableSpec

TABLE_FIELDS = ("deadband", "gain", "punch", "saturation")
N_CTRL, N_CHAN, N_IN = 3, 2, 3   # controllers x channels x inputs, as in policy.py


class ExportError(ValueError):
    """A `.npz` that is not a valid export for this robot; the message names the field."""


class Export(NamedTuple):
    """A loaded export: NumPy arrays and the parsed JSON sections."""

    table: dict            # TABLE_FIELDS -> float32 array (*cells, 3, 2, 3)
    edges: dict            # imu / gyro / foot -> float64 (n,)
    use: dict              # ws / ps_hip / ps_step -> bool
    recovery_limits: np.ndarray
    recovery: dict
    walk: dict
    walk_tau_s: float
    walk_com_height_m: float
    walk_t_step_s: float
    sensors: dict
    leg_hip_pos: np.ndarray | None   # None: not recorded (schema version 1)
    leg_lengths: np.ndarray | None
    control_hz: float
    dt_s: float
    config: dict
    robot_name: str
    robot_mjcf_sha256: str
    policy_kind: str = "table"
    mlp: dict | None = None   # obs_mean, obs_std, weights [(in, out)], biases [(out,)]
    schema_version: int = 0   # the file's; `save` writes SCHEMA_VERSION
    bounds: dict | None = None   # gyro (3,), accel (3,), encoder (12, 2); see `reading_bounds`
    leg_sign: np.ndarray = np.ones((2, 6))    # leg angle = sign * joint angle + zero
    leg_zero: np.ndarray = np.zeros((2, 6))
    mass: dict | None = None   # upper_kg, upper_com_m, leg_kg, leg_com_m (`robot.MassModel`)
    step: dict | None = None   # capture_reach, capture_t_step, foot_edges (`StepGeometry`)

    def cells(self) -> tuple[int, ...]:
        return cells(self.edges, self.use)


def cells(edges: dict, use: dict) -> tuple[int, ...]:
    """The table's cell axes: the bins of θ_IMU, θ_gyro, θ_foot, then WS, PS_hip, PS_step."""
    return (len(edges["imu"]) + 1, len(edges["gyro"]) + 1, len(edges["foot"]) + 1,
            4 if use["ws"] else 1, 2 if use["ps_hip"] else 1, 2 if use["ps_step"] else 1)


# The learned tables kept in the repo and their manifest; its `robot` entry names the one the
# robot should run (assets/tables/README.md).
TABLES_DIR = Path(__file__).resolve().parents[2] / "assets" / "tables"


def robot_table(tables_dir: str | os.PathLike = TABLES_DIR) -> Path:
    """The export the robot should run: the file `tables.json`'s `robot` entry names."""
    manifest = Path(tables_dir) / "tables.json"
    try:
        tables = json.loads(manifest.read_text())
        name = tables["robot"]["table"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ExportError(f"{manifest}: not a readable manifest with a robot entry") from None
    try:
        path = Path(tables_dir) / tables["tables"][name]["file"]
    except (KeyError, TypeError):
        raise ExportError(f"{manifest}: robot table {name!r} is not among its tables") from None
    if not path.is_file():
        raise ExportError(f"{manifest}: the robot table {path.name} is not there")
    return path


# --- the readings' physical bounds (schema version 6) -----------------------------------------
# A reading past them is no measurement of this robot: the runtime drops that tick.
# Gyro: ±2000 deg/s (34.9 rad/s), the widest range of the MEMS gyros such robots carry; a
# robot 0.56 m tall falling over turns at about sqrt(3 g / h) ~ 7 rad/s; MuJoCo C trials with
# the robot's table (8 directions, 1-5 N s, standing and walking) hand the runtime at most
# 8.3 rad/s before a fall.
GYRO_FULL_SCALE_RAD_S = float(np.radians(2000.0))
# Accelerometer: ±16 g, likewise; those trials read at most 4 g (39 m/s^2, a foot's impact).
ACCEL_FULL_SCALE_M_S2 = 16.0 * 9.80665
# Encoders: the MJCF's joint range (the servo's travel: the servo law clips its goal to it),
# widened by this, since the model's joints are not limited and load pushes a joint past
# its range (up to 0.07 rad, a knee, in those trials before a fall).
ENCODER_MARGIN_RAD = 0.25
N_LEG = 12
DEFAULT_BOUNDS = {"gyro": np.full(3, GYRO_FULL_SCALE_RAD_S),
                  "accel": np.full(3, ACCEL_FULL_SCALE_M_S2),
                  "encoder": np.tile([-np.pi, np.pi], (N_LEG, 1))}


def reading_bounds(robot) -> dict[str, np.ndarray]:
    """The bounds `save` writes for `robot`: gyro and accelerometer per axis (a sensor's
    `cutoff` in the MJCF where it has one, else the full scales above) and the leg
    encoders' [lo, hi] (the MJCF's ranges ± `ENCODER_MARGIN_RAD`)."""
    spec, m = robot.spec, robot.model

    def scale(adr, full):
        ids = [s for s in range(m.nsensor) if int(m.sensor_adr[s]) == adr]
        cut = float(m.sensor_cutoff[ids[0]]) if ids else 0.0
        return np.full(3, cut if cut > 0 else full)

    rng = np.asarray(spec.joint_range[:N_LEG], np.float64)
    return {"gyro": scale(spec.gyro_adr, GYRO_FULL_SCALE_RAD_S),
            "accel": scale(spec.accel_adr, ACCEL_FULL_SCALE_M_S2),
            "encoder": rng + np.array([-ENCODER_MARGIN_RAD, ENCODER_MARGIN_RAD])}


def mjcf_sha256(mjcf: str | os.PathLike) -> str:
    """sha256 over the MJCF file and the files it includes (in order of inclusion)."""
    h = hashlib.sha256()
    seen: list[Path] = []

    def add(path: Path):
        if path in seen:
            return
        seen.append(path)
        text = path.read_bytes()
        h.update(text)
        for inc in re.findall(rb'<include\s+file="([^"]+)"', text):
            add(path.parent / inc.decode())

    add(Path(mjcf).resolve())
    return h.hexdigest()


def to_arrays(cfg, robot, policy) -> dict[str, np.ndarray]:
    given, cfg = cfg, config_lib.resolved(cfg, robot.spec.scale)  # config_json keeps `given`;
    # the sections the runtime reads hold the numbers the robot runs with
    """The export's named arrays for `policy` trained under `cfg`: a table
    (`policy.TableParams`) or an MLP (`mlp.MLPPolicy`)."""
    from pushrec_jax.control import lipm  # boundary: load() stays JAX-free
    from pushrec_jax.control import mlp as mlp_lib  # boundary: load() stays JAX-free

    spec, rec = cfg.table, cfg.recovery
    if isinstance(policy, mlp_lib.MLPPolicy):
        kind = "mlp"
        arrays = {"mlp_obs_mean": np.asarray(policy.obs_mean, np.float32),
                  "mlp_obs_std": np.asarray(policy.obs_std, np.float32),
                  "mlp_n_layers": np.asarray(len(policy.weights), np.int32)}
        for i, (w, b) in enumerate(zip(policy.weights, policy.biases)):
            arrays[f"mlp_w{i}"] = np.asarray(w, np.float32)
            arrays[f"mlp_b{i}"] = np.asarray(b, np.float32)
    else:
        kind = "table"
        arrays = {f"table_{n}": np.asarray(getattr(policy, n), np.float32)
                  for n in TABLE_FIELDS}
        arrays.update(
            table_imu_edges=np.asarray(spec.imu_edges, np.float64).reshape(-1),
            table_gyro_edges=np.asarray(spec.gyro_edges, np.float64).reshape(-1),
            table_foot_edges=np.asarray(spec.foot_edges, np.float64).reshape(-1),
            table_use_ws=np.asarray(spec.use_ws),
            table_use_ps_hip=np.asarray(spec.use_ps_hip),
            table_use_ps_step=np.asarray(spec.use_ps_step))
    for n, a in arrays.items():
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ExportError(f"{n}: refusing to export non-finite values")
    com_h = robot.spec.com_height_m
    bounds = reading_bounds(robot)
    step = step_geometry(cfg, robot)
    arrays.update(
        schema_version=np.asarray(SCHEMA_VERSION, np.int32),
        policy_kind=np.asarray(kind),
        robot_name=np.asarray(robot_desc_name(robot)),
        robot_mjcf_sha256=np.asarray(mjcf_sha256(robot_mjcf(robot))),
        recovery_limits=np.asarray([rec.p_aux_max_m, rec.theta_target_max_rad,
                                    rec.x_capture_max_m], np.float32),
        recovery_json=np.asarray(json.dumps(config_lib.to_dict(rec), sort_keys=True)),
        walk_json=np.asarray(json.dumps(config_lib.to_dict(cfg.walk), sort_keys=True)),
        walk_tau_s=np.asarray(cfg.walk.tau_s if cfg.walk.tau_s is not None
                              else float(lipm.tau_from_height(com_h)), np.float32),
        walk_com_height_m=np.asarray(com_h, np.float32),
        walk_t_step_s=np.asarray(cfg.walk.t_step_s, np.float32),
        sensors_json=np.asarray(json.dumps(config_lib.to_dict(cfg.sensors), sort_keys=True)),
        leg_hip_pos=np.asarray(robot.spec.leg.hip_pos, np.float64),
        leg_lengths=np.asarray([robot.spec.leg.thigh_m, robot.spec.leg.shank_m,
                                robot.spec.leg.ankle_to_sole_m], np.float64),
        leg_joint_sign=np.asarray(robot.spec.leg.sign, np.float64),
        leg_joint_zero=np.asarray(robot.spec.leg.zero, np.float64),
        **{f"com_{k}": np.asarray(v, np.float64) for k, v in
           robot.spec.mass._asdict().items()},
        **{f"step_{k}": np.asarray(v, np.float64) for k, v in step.items()},
        control_hz=np.asarray(cfg.sim.control_hz, np.float32),
        dt_s=np.asarray(cfg.sim.dt_s, np.float32),
        config_json=np.asarray(config_lib.to_json(given)),
        **{f"bounds_{u}": np.asarray(bounds[k], np.float64) for k, u in BOUNDS_UNITS.items()},
    )
    return arrays


def step_geometry(cfg, robot) -> dict:
    """`recovery.StepGeometry` but τ (the export's `walk_tau_s`), as NumPy: {capture_reach
    (3,), capture_t_step (), foot_edges (2, 4)} (`STEP_SHAPES`)."""
    from pushrec_jax.control import walk  # boundary: load() stays JAX-free

    p = walk.walk_params(cfg.walk, robot.spec)
    return {"capture_reach_m": np.asarray(p.capture_reach), "capture_t_step_s":
            np.asarray(p.capture_t_step), "foot_edges_m": np.asarray(p.foot_edges)}


def robot_desc_name(robot) -> str:
    return robot.spec.description.name


def robot_mjcf(robot) -> Path:
    return Path(robot.spec.description.mjcf)


def replace_atomic(path: str | os.PathLike, write, prefix: str | None = None,
                   suffix: str | None = None) -> Path:
    """`write(tmp_path)` to a temporary file beside `path`, flushed to disk, then renamed
    over `path`: a crash mid-write leaves any previous file intact. The temporary file is
    `.{stem}.tmp*{suffix}` unless `prefix` / `suffix` say otherwise (the same suffix by
    default, so writers that go by it still can). Every atomic file of the project comes
    through here: exports, checkpoints, the run folder's files."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp" if prefix is None else prefix,
                               suffix=path.suffix if suffix is None else suffix,
                               dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        umask = os.umask(0)          # mkstemp makes 0600: the mode a plain open() gives
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_npz_atomic(path: str | os.PathLike, arrays: dict) -> Path:
    """`np.savez` of `arrays` to `path` through `replace_atomic` (its folder made first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:   # a file object: savez would add ".npz" to the name
            np.savez(f, **arrays)

    return replace_atomic(path, write, prefix=f".{path.name}.", suffix=".tmp")


def save(path: str | os.PathLike, cfg, robot, policy) -> Path:
    """Write the export of a table or an MLP atomically (`write_npz_atomic`)."""
    return write_npz_atomic(path, to_arrays(cfg, robot, policy))


# --- the schema, by version -----------------------------------------------------------------
# A version is a field set: the arrays every export of it holds, the arrays of each policy
# kind, and the keys of `recovery_json` the runtime reads. Each version adds to the one before.
COMMON_V1 = ("schema_version", "policy_kind", "robot_name", "robot_mjcf_sha256",
             "recovery_limits", "recovery_json", "walk_json", "walk_tau_s", "walk_com_height_m",
             "walk_t_step_s", "sensors_json", "control_hz", "dt_s", "config_json")
LEG = ("leg_hip_pos", "leg_lengths")
TABLE_ARRAYS = (tuple(f"table_{n}" for n in TABLE_FIELDS)
                + ("table_imu_edges", "table_gyro_edges", "table_foot_edges",
                   "table_use_ws", "table_use_ps_hip", "table_use_ps_step"))
MLP_ARRAYS = ("mlp_obs_mean", "mlp_obs_std", "mlp_n_layers")   # and mlp_w{i}, mlp_b{i}
RECOVERY_V1 = ("hip_reach", "hip_timeout_s", "hip_return_s", "hip_arms", "swing_kp_scale",
               "level_swing")
SENSORS_KEYS = ("filter_tau_s",)
BOUNDS_UNITS = {"gyro": "gyro_rad_s", "accel": "accel_m_s2", "encoder": "encoder_rad"}
BOUNDS = tuple(f"bounds_{u}" for u in BOUNDS_UNITS.values())
LEG_FRAME = ("leg_joint_sign", "leg_joint_zero")
MASS_SHAPES = {"upper_kg": (), "upper_com_m": (3,), "leg_kg": (2, 6), "leg_com_m": (2, 6, 3)}
MASS = tuple(f"com_{k}" for k in MASS_SHAPES)
STEP_SHAPES = {"capture_reach_m": (3,), "capture_t_step_s": (), "foot_edges_m": (2, 4)}
STEP = tuple(f"step_{k}" for k in STEP_SHAPES)
STEP_KEYS = ("step_mode", "xi_gain", "xi_reference", "xi_reaim", "xi_reaim_until",
             "capture_steps_max", "capture_t_min_share")


class Schema(NamedTuple):
    arrays: tuple[str, ...]            # every export of this version
    kinds: dict[str, tuple[str, ...]]  # policy_kind -> its own arrays
    recovery_keys: tuple[str, ...]     # recovery_json keys the runtime reads


_V1 = Schema(COMMON_V1, {"table": TABLE_ARRAYS}, RECOVERY_V1)
_V2 = _V1._replace(arrays=COMMON_V1 + LEG)                  # leg geometry: θ_foot's FK
_V3 = _V2._replace(kinds={"table": TABLE_ARRAYS, "mlp": MLP_ARRAYS})   # the PPO MLP
_V4 = _V3._replace(recovery_keys=RECOVERY_V1 + ("mlp_deadband",))     # the MLP's trigger
_V5 = _V4._replace(recovery_keys=_V4.recovery_keys + ("step_add_axis",))  # re-aimed steps
_V6 = _V5._replace(arrays=_V5.arrays + BOUNDS)              # the readings' bounds
_V7 = _V6._replace(arrays=_V6.arrays + LEG_FRAME)           # the leg joints' signs, zeros
_V8 = _V7._replace(arrays=_V7.arrays + MASS)                # the state estimate's masses
_V9 = _V8._replace(arrays=_V8.arrays + STEP,                # the state step mode
                   recovery_keys=_V8.recovery_keys + STEP_KEYS)
SCHEMAS = {1: _V1, 2: _V2, 3: _V3, 4: _V4, 5: _V5, 6: _V6, 7: _V7, 8: _V8, 9: _V9}
SCHEMA_VERSION = max(SCHEMAS)           # what `save` writes
CURRENT = SCHEMAS[SCHEMA_VERSION]
POLICY_KINDS = tuple(CURRENT.kinds)
# What a field takes in a file whose version lacks it. Version-1 files were written while
# versions 2-5's fields were added, so a later field a file carries is read and checked
# whatever its version; only an absent one takes its default.
ARRAY_DEFAULTS = {"leg_hip_pos": None, "leg_lengths": None}   # not recorded
RECOVERY_DEFAULTS = {k: getattr(config_lib.RecoveryConfig(), k)
                     for k in ("mlp_deadband", "step_add_axis") + STEP_KEYS}

_SCALARS = {"schema_version": "i", "control_hz": "f", "dt_s": "f", "walk_tau_s": "f",
            "walk_com_height_m": "f", "walk_t_step_s": "f", "table_use_ws": "b",
            "table_use_ps_hip": "b", "table_use_ps_step": "b", "mlp_n_layers": "i"}
_STRINGS = ("policy_kind", "robot_name", "robot_mjcf_sha256", "recovery_json", "walk_json",
            "sensors_json", "config_json")
_JSON = ("recovery_json", "walk_json", "sensors_json", "config_json")


def load(path: str | os.PathLike, robot=None) -> Export:
    """Read and check an export of any version in `SCHEMAS`; with `robot`, also that it was
    made for this robot's MJCF.

    Raises `ExportError` naming the file and the field: not a `.npz` (or truncated), a
    version this loader does not read, a field missing for its version, a wrong type or
    shape, non-finite numbers, another robot.
    """
    where = Path(path).name
    raw = _read_npz(path)
    version = _version(raw, where)
    kind = _policy_kind(raw, where)
    _require(raw, version, kind, where)
    vals = {k: _scalar(raw, k, sk, where) for k, sk in _SCALARS.items() if k in raw}
    vals.update((k, _string(raw, k, where)) for k in _STRINGS)
    sections = _sections(vals, version, where)
    limits, leg_hip_pos, leg_lengths = _common_arrays(raw, where)
    table, edges, use, mlp = {}, {}, {}, None
    if kind == "table":
        edges, use = _table_edges(raw, vals, where)
        table = _table(raw, edges, use, where)
    else:
        mlp = _check_mlp(raw, vals["mlp_n_layers"], where)
    ex = Export(table, edges, use, limits, sections["recovery_json"], sections["walk_json"],
                vals["walk_tau_s"], vals["walk_com_height_m"], vals["walk_t_step_s"],
                sections["sensors_json"], leg_hip_pos, leg_lengths, vals["control_hz"],
                vals["dt_s"], sections["config_json"], vals["robot_name"],
                vals["robot_mjcf_sha256"], kind, mlp, version, _bounds(raw, where),
                *_leg_frame(raw, where), _mass(raw, where), _step(raw, where))
    if ex.recovery["step_mode"] == "state" and (ex.step is None or ex.mass is None):
        raise ExportError(f"{where}: field 'recovery_json': step_mode 'state' needs the mass "
                          f"model and the step geometry (schema version 9)")
    if robot is not None:
        _check_robot(ex, robot, where)
    return ex


def _read_npz(path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such file")
    try:
        with open(path, "rb") as f:
            zip_magic = f.read(4) == b"PK\x03\x04"
    except OSError as err:
        raise ExportError(f"{path.name}: not readable: {err.strerror}") from None
    if not zip_magic:     # np.load would take it for a pickle and advise allow_pickle
        raise ExportError(f"{path.name}: not an .npz export (not a zip file)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise ExportError(f"{path.name}: not a readable .npz export (truncated or corrupt?): "
                          f"{err}") from None


def _version(raw, where) -> int:
    """The file's `schema_version`, one of `SCHEMAS`, or an error naming it."""
    if "schema_version" not in raw:
        raise ExportError(f"{where}: missing field 'schema_version'")
    version = _scalar(raw, "schema_version", "i", where)
    if version not in SCHEMAS:
        raise ExportError(f"{where}: field 'schema_version' is {version}: this loader reads "
                          f"versions {min(SCHEMAS)}-{max(SCHEMAS)}")
    return version


def _policy_kind(raw, where) -> str:
    kind = _string(raw, "policy_kind", where)
    if kind not in POLICY_KINDS:
        raise ExportError(f"{where}: field 'policy_kind' is {kind!r}; known: "
                          f"{', '.join(POLICY_KINDS)}")
    return kind


def _require(raw, version, kind, where) -> None:
    """Every array the file's version holds, and its policy kind's (a kind of a later
    version too: files stamped 1 hold MLPs)."""
    need = SCHEMAS[version].arrays + CURRENT.kinds[kind]
    missing = [k for k in need if k not in raw]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise ExportError(f"{where}: missing field '{missing[0]}' (schema_version {version}, "
                          f"policy_kind {kind!r}){more}")


def _scalar(raw, k, sk, where):
    a = raw[k]
    ok = a.shape == () and {"i": a.dtype.kind in "iu", "f": a.dtype.kind in "fiu",
                            "b": a.dtype.kind == "b"}[sk]
    if not ok or (sk == "f" and not np.isfinite(a)):
        raise ExportError(f"{where}: field '{k}' must be a finite scalar of kind {sk}, got "
                          f"{a.dtype} {a.shape}")
    return a.item()


def _string(raw, k, where) -> str:
    if k not in raw:
        raise ExportError(f"{where}: missing field '{k}'")
    if raw[k].shape != () or raw[k].dtype.kind != "U":
        raise ExportError(f"{where}: field '{k}' must be a string")
    return str(raw[k])


def _sections(vals, version, where) -> dict[str, dict]:
    """The JSON sections; `recovery_json` with the keys its version lacks at their defaults."""
    out = {}
    for k in _JSON:
        try:
            out[k] = json.loads(vals[k])
        except json.JSONDecodeError:
            raise ExportError(f"{where}: field '{k}' is not valid JSON") from None
        if not isinstance(out[k], dict):
            raise ExportError(f"{where}: field '{k}' is not a JSON object")
    for field, keys, have in (("recovery_json", SCHEMAS[version].recovery_keys,
                               out["recovery_json"]),
                              ("sensors_json", SENSORS_KEYS, out["sensors_json"])):
        missing = [key for key in keys if key not in have]
        if missing:
            raise ExportError(f"{where}: field '{field}' has no '{missing[0]}' (schema_version "
                              f"{version})")
    rec = dict(RECOVERY_DEFAULTS, **out["recovery_json"])
    if not 0.0 <= float(rec["mlp_deadband"]) < 1.0:
        raise ExportError(f"{where}: field 'recovery_json': mlp_deadband must be in [0, 1), "
                          f"got {rec['mlp_deadband']}")
    try:
        config_lib.RecoveryConfig(**{k: rec[k] for k in STEP_KEYS}).validate()
    except (config_lib.ConfigError, TypeError) as err:
        raise ExportError(f"{where}: field 'recovery_json': {err}") from None
    out["recovery_json"] = rec
    return out


def _common_arrays(raw, where):
    """recovery_limits, and the leg geometry where the file has it (None where not)."""
    lim = raw["recovery_limits"]
    if lim.shape != (3,) or lim.dtype.kind != "f" or not np.all(np.isfinite(lim)) \
            or np.any(lim <= 0):
        raise ExportError(f"{where}: field 'recovery_limits' must be 3 positive floats")
    leg = dict(ARRAY_DEFAULTS)
    for k, shape in (("leg_hip_pos", (2, 3)), ("leg_lengths", (3,))):
        if k not in raw:
            continue
        a = raw[k]
        if a.shape != shape or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            raise ExportError(f"{where}: field '{k}' must be finite floats of shape {shape}")
        leg[k] = a.astype(np.float64)
    if leg["leg_lengths"] is not None and np.any(leg["leg_lengths"] <= 0):
        raise ExportError(f"{where}: field 'leg_lengths' must be positive")
    return lim.astype(np.float32), leg["leg_hip_pos"], leg["leg_lengths"]


def _leg_frame(raw, where) -> tuple[np.ndarray, np.ndarray]:
    """The leg joints' signs (each +1 or -1) and zeros (rad), (2, 6) each; a file before
    version 7 has DARwIn-HP's: every sign +1, every zero 0."""
    sign, zero = np.ones((2, 6)), np.zeros((2, 6))
    if "leg_joint_sign" in raw:
        sign = raw["leg_joint_sign"]
        if sign.shape != (2, 6) or not np.all(np.abs(sign) == 1):
            raise ExportError(f"{where}: field 'leg_joint_sign' must be (2, 6) of +1 or -1")
    if "leg_joint_zero" in raw:
        zero = raw["leg_joint_zero"]
        if zero.shape != (2, 6) or zero.dtype.kind != "f" or not np.all(np.isfinite(zero)):
            raise ExportError(f"{where}: field 'leg_joint_zero' must be finite floats of "
                              f"shape (2, 6)")
    return np.asarray(sign, np.float64), np.asarray(zero, np.float64)


def _group(raw, prefix: str, shapes: dict, what: str, where) -> dict | None:
    """The fields `prefix` + each key of `shapes`, whole (all or none) and each finite floats
    of its shape, as float64 by key; None when the file has none of them."""
    if not any(f"{prefix}{k}" in raw for k in shapes):
        return None
    out = {}
    for k, shape in shapes.items():
        field = f"{prefix}{k}"
        if field not in raw:
            raise ExportError(f"{where}: missing field '{field}' ({what} is whole or absent)")
        a = raw[field]
        if a.shape != shape or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            raise ExportError(f"{where}: field '{field}' must be finite floats of shape {shape}")
        out[k] = a.astype(np.float64)
    return out


def _mass(raw, where) -> dict | None:
    """The mass model (`MASS_SHAPES`), finite, masses >= 0 and the upper body's > 0; None
    for a file before version 8."""
    out = _group(raw, "com_", MASS_SHAPES, "the mass model", where)
    if out is None:
        return None
    if not out["upper_kg"] > 0 or np.any(out["leg_kg"] < 0):
        raise ExportError(f"{where}: field 'com_upper_kg' must be > 0 and 'com_leg_kg' >= 0")
    out["upper_kg"] = float(out["upper_kg"])
    return out


def _step(raw, where) -> dict | None:
    """The step geometry (`STEP_SHAPES`), finite, the reach and duration > 0, each sole box
    heel < toe and right < left; None for a file before version 9."""
    out = _group(raw, "step_", STEP_SHAPES, "the step geometry", where)
    if out is None:
        return None
    e = out["foot_edges_m"]
    if np.any(out["capture_reach_m"] <= 0) or not out["capture_t_step_s"] > 0 \
            or np.any(e[:, 0] >= e[:, 1]) or np.any(e[:, 2] >= e[:, 3]):
        raise ExportError(f"{where}: fields 'step_*': the reach and duration must be > 0 and "
                          f"each sole box heel < toe, right < left")
    return out


def _bounds(raw, where) -> dict[str, np.ndarray]:
    """The readings' bounds (`reading_bounds`); a field the file lacks at `DEFAULT_BOUNDS`.
    Each must be finite, > 0 per axis for the rates, lo < hi for the encoders."""
    out = {}
    for k, u in BOUNDS_UNITS.items():
        field = f"bounds_{u}"
        if field not in raw:
            out[k] = DEFAULT_BOUNDS[k].copy()
            continue
        a, shape = raw[field], DEFAULT_BOUNDS[k].shape
        if a.shape != shape or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            raise ExportError(f"{where}: field '{field}' must be finite floats of shape {shape}")
        if (k != "encoder" and np.any(a <= 0)) or (k == "encoder" and np.any(a[:, 0] >= a[:, 1])):
            raise ExportError(f"{where}: field '{field}' must be " + (
                "> 0 per axis" if k != "encoder" else "[lo, hi] with lo < hi per joint"))
        out[k] = a.astype(np.float64)
    return out


def _table_edges(raw, vals, where):
    edges = {}
    for n in ("imu", "gyro", "foot"):
        e = raw[f"table_{n}_edges"]
        if e.ndim != 1 or e.dtype.kind != "f" or not np.all(np.isfinite(e)) \
                or np.any(np.diff(e) <= 0) or np.any(e <= 0):
            raise ExportError(f"{where}: field 'table_{n}_edges' must be positive increasing "
                              f"floats")
        edges[n] = e.astype(np.float64)
    return edges, {n: bool(vals[f"table_use_{n}"]) for n in ("ws", "ps_hip", "ps_step")}


def _table(raw, edges, use, where) -> dict[str, np.ndarray]:
    """The four parameter arrays, each of the shape the bins and phases give."""
    want = cells(edges, use) + (N_CTRL, N_CHAN, N_IN)
    table = {}
    for n in TABLE_FIELDS:
        a = raw[f"table_{n}"]
        if a.shape != want or a.dtype != np.float32:
            raise ExportError(f"{where}: field 'table_{n}' has {a.dtype} {a.shape}, the bin "
                              f"edges ask for float32 {want}")
        if not np.all(np.isfinite(a)):
            raise ExportError(f"{where}: field 'table_{n}' holds non-finite numbers")
        if n in ("deadband", "saturation") and np.any(a < 0):
            raise ExportError(f"{where}: field 'table_{n}' must be >= 0")
        table[n] = a
    return table


def robot_of(ex: Export) -> str:
    """The robot an export was made for, as its config names it (`Config.robot`: a shipped
    robot's name or a robot.json path); exports from before robots were chosen are
    DARwIn-HP's."""
    return str(ex.config.get("robot", "darwin_hp"))


def _check_robot(ex, robot, where) -> None:
    name, sha = robot_desc_name(robot), mjcf_sha256(robot_mjcf(robot))
    if ex.robot_name != name:
        raise ExportError(f"{where}: field 'robot_name' is {ex.robot_name!r}, this robot is "
                          f"{name!r}")
    if ex.robot_mjcf_sha256 != sha:
        raise ExportError(f"{where}: field 'robot_mjcf_sha256' does not match "
                          f"{robot_mjcf(robot).name} (exported for another model version)")


MLP_OBS, MLP_OUT_MIN = 13, 6   # env.OBS_SIZE; at least the 6 action means


def _check_mlp(raw, n_layers, where) -> dict:
    if n_layers < 1:
        raise ExportError(f"{where}: field 'mlp_n_layers' must be >= 1, got {n_layers}")
    out = {}
    for k in ("mlp_obs_mean", "mlp_obs_std"):
        a = raw[k]
        if a.shape != (MLP_OBS,) or a.dtype != np.float32 or not np.all(np.isfinite(a)):
            raise ExportError(f"{where}: field '{k}' must be finite float32 ({MLP_OBS},)")
        out[k[4:]] = a
    if np.any(out["obs_std"] <= 0):
        raise ExportError(f"{where}: field 'mlp_obs_std' must be > 0")
    weights, biases, width = [], [], MLP_OBS
    for i in range(n_layers):
        for k in (f"mlp_w{i}", f"mlp_b{i}"):
            if k not in raw:
                raise ExportError(f"{where}: missing field '{k}' (mlp_n_layers is {n_layers})")
        w, b = raw[f"mlp_w{i}"], raw[f"mlp_b{i}"]
        if w.ndim != 2 or w.shape[0] != width or w.dtype != np.float32 \
                or not np.all(np.isfinite(w)):
            raise ExportError(f"{where}: field 'mlp_w{i}' has {w.dtype} {w.shape}, expected "
                              f"finite float32 ({width}, n)")
        if b.shape != (w.shape[1],) or b.dtype != np.float32 or not np.all(np.isfinite(b)):
            raise ExportError(f"{where}: field 'mlp_b{i}' has {b.dtype} {b.shape}, expected "
                              f"finite float32 ({w.shape[1]},)")
        weights.append(w)
        biases.append(b)
        width = w.shape[1]
    if width < MLP_OUT_MIN:
        raise ExportError(f"{where}: field 'mlp_w{n_layers - 1}' has {width} outputs, need at "
                          f"least {MLP_OUT_MIN}")
    out.update(weights=weights, biases=biases)
    return out


def merge_stop_cells(standing: str | os.PathLike, walking: str | os.PathLike,
                     out: str | os.PathLike) -> Path:
    """Write one export for standing and walking (`policy.with_stop_cells`): the `walking`
    export with its STOP cells from the `standing` one, everything else (the config
    included) kept from `walking`. Both must be tables of one spec with a walk-state axis,
    for one robot, control rate and controller (recovery, walk and sensors as this code
    reads them: a field an older export lacks takes its default); `ExportError` says in
    one line what differs. The output is written atomically, so `out` may be an input."""
    from pushrec_jax.control import policy  # boundary: load() stays JAX-free

    st, wk = load(standing), load(walking)
    pair = f"{standing} and {walking}"
    for path, ex in ((standing, st), (walking, wk)):
        if ex.policy_kind != "table":
            raise ExportError(f"{path}: policy_kind is {ex.policy_kind!r}, only tables merge")
    spec = table_spec(wk)
    if table_spec(st) != spec:
        raise ExportError(f"{pair}: the tables have different bins or phases")
    if not spec.use_ws:
        raise ExportError(f"{walking}: field 'table_use_ws' is false: the table has no STOP "
                          f"cells to merge")
    same = [("robot_mjcf_sha256", st.robot_mjcf_sha256, wk.robot_mjcf_sha256),
            ("control_hz", st.control_hz, wk.control_hz), ("dt_s", st.dt_s, wk.dt_s)]
    for field, cls in (("recovery", config_lib.RecoveryConfig),
                       ("walk", config_lib.WalkConfig), ("sensors", config_lib.SensorConfig)):
        try:
            same.append((f"{field}_json", config_lib.from_dict(cls, getattr(st, field)),
                         config_lib.from_dict(cls, getattr(wk, field))))
        except (config_lib.ConfigError, TypeError) as err:
            raise ExportError(f"{pair}: field '{field}_json' does not parse: {err}") from None
    for field, a, b in same:
        if a != b:
            raise ExportError(f"{pair}: field '{field}' differs (trained for another robot "
                              f"or controller)")
    with np.load(walking, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    merged = policy.with_stop_cells(table_params(wk), table_params(st), spec)
    for n in TABLE_FIELDS:
        arrays[f"table_{n}"] = np.asarray(getattr(merged, n), np.float32)
    return write_npz_atomic(out, arrays)


def mlp_policy(ex: Export):
    """The MLP as an `mlp.MLPPolicy` of JAX arrays."""
    import jax.numpy as jnp  # boundary: load() stays JAX-free

    from pushrec_jax.control import mlp as mlp_lib  # boundary: load() stays JAX-free

    if ex.policy_kind != "mlp":
        raise ExportError(f"policy_kind is {ex.policy_kind!r}, not 'mlp'")
    m = ex.mlp
    return mlp_lib.MLPPolicy(jnp.asarray(m["obs_mean"]), jnp.asarray(m["obs_std"]),
                             tuple(jnp.asarray(w) for w in m["weights"]),
                             tuple(jnp.asarray(b) for b in m["biases"]))


def table_params(ex: Export):
    """The table as a `policy.TableParams` of JAX arrays."""
    import jax.numpy as jnp  # boundary: load() stays JAX-free

    from pushrec_jax.control import policy  # boundary: load() stays JAX-free

    if ex.policy_kind != "table":
        raise ExportError(f"policy_kind is {ex.policy_kind!r}, not 'table'")

    return policy.TableParams(*(jnp.asarray(ex.table[n]) for n in TABLE_FIELDS))


def table_spec(ex: Export):
    """The `TableSpec` the export was trained with."""

    return TableSpec(tuple(float(x) for x in ex.edges["imu"]),
                     tuple(float(x) for x in ex.edges["gyro"]),
                     tuple(float(x) for x in ex.edges["foot"]),
                     ex.use["ws"], ex.use["ps_hip"], ex.use["ps_step"])
