"""The robot `.npz`: the trained high-level table and everything the robot needs with it.

Flat named arrays, no pickle (DESIGN: export). One file holds:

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
| `control_hz`, `dt_s` | control rate and physics step of training |
| `config_json` | the whole training `Config` as JSON |

The `table_*` fields belong to `policy_kind` "table", the `mlp_*` fields to "mlp"; the rest
is common. `save` writes through a temporary file and renames it, so an existing export is never left
half-written. `load` checks every field and raises `ExportError` with one line naming it.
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

SCHEMA_VERSION = 1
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
    leg_hip_pos: np.ndarray
    leg_lengths: np.ndarray
    control_hz: float
    dt_s: float
    config: dict
    robot_name: str
    robot_mjcf_sha256: str
    policy_kind: str = "table"
    mlp: dict | None = None   # obs_mean, obs_std, weights [(in, out)], biases [(out,)]

    def cells(self) -> tuple[int, ...]:
        return (len(self.edges["imu"]) + 1, len(self.edges["gyro"]) + 1,
                len(self.edges["foot"]) + 1, 4 if self.use["ws"] else 1,
                2 if self.use["ps_hip"] else 1, 2 if self.use["ps_step"] else 1)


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
        control_hz=np.asarray(cfg.sim.control_hz, np.float32),
        dt_s=np.asarray(cfg.sim.dt_s, np.float32),
        config_json=np.asarray(config_lib.to_json(cfg)),
    )
    return arrays


def robot_desc_name(robot) -> str:
    return robot.spec.description.name


def robot_mjcf(robot) -> Path:
    return Path(robot.spec.description.mjcf)


def write_npz_atomic(path: str | os.PathLike, arrays: dict) -> Path:
    """`np.savez` through a temporary file in the same folder, flushed, then renamed over
    `path`: a crash mid-write leaves any previous file intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file 0600: give it the mode a plain open() would (umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save(path: str | os.PathLike, cfg, robot, policy) -> Path:
    """Write the export of a table or an MLP atomically (`write_npz_atomic`)."""
    return write_npz_atomic(path, to_arrays(cfg, robot, policy))


_SCALARS = {
    "schema_version": "i", "control_hz": "f", "dt_s": "f", "walk_tau_s": "f",
    "walk_com_height_m": "f", "walk_t_step_s": "f",
}
_TABLE_SCALARS = {"table_use_ws": "b", "table_use_ps_hip": "b", "table_use_ps_step": "b"}
_STRINGS = ("policy_kind", "robot_name", "robot_mjcf_sha256", "recovery_json", "walk_json",
            "sensors_json", "config_json")
REQUIRED = tuple(_SCALARS) + _STRINGS + ("recovery_limits", "leg_hip_pos", "leg_lengths")
REQUIRED_TABLE = (tuple(_TABLE_SCALARS) + tuple(f"table_{n}" for n in TABLE_FIELDS)
                  + ("table_imu_edges", "table_gyro_edges", "table_foot_edges"))
REQUIRED_MLP = ("mlp_obs_mean", "mlp_obs_std", "mlp_n_layers")
POLICY_KINDS = ("table", "mlp")


def load(path: str | os.PathLike, robot=None) -> Export:
    """Read and check an export; with `robot`, also that it was made for this robot's MJCF.

    Raises `ExportError` naming the file and the field: not a `.npz` (or truncated), a
    missing field, a wrong type or shape, non-finite numbers, another schema or robot.
    """
    path = Path(path)
    where = path.name
    if not path.is_file():
        raise ExportError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise ExportError(f"{where}: not a readable .npz export (truncated or corrupt?): "
                          f"{err}") from None
    missing = [k for k in REQUIRED if k not in raw]
    if missing:
        raise ExportError(f"{where}: missing field '{missing[0]}'"
                          + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    for k in _STRINGS:
        if raw[k].shape != () or raw[k].dtype.kind != "U":
            raise ExportError(f"{where}: field '{k}' must be a string")
    kind = str(raw["policy_kind"])
    if kind not in POLICY_KINDS:
        raise ExportError(f"{where}: field 'policy_kind' is {kind!r}; known: "
                          f"{', '.join(POLICY_KINDS)}")
    need = REQUIRED_TABLE if kind == "table" else REQUIRED_MLP
    missing = [k for k in need if k not in raw]
    if missing:
        raise ExportError(f"{where}: missing field '{missing[0]}' (policy_kind {kind!r})"
                          + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    vals = {}
    scalars = dict(_SCALARS, **(_TABLE_SCALARS if kind == "table" else {"mlp_n_layers": "i"}))
    for k, sk in scalars.items():
        a = raw[k]
        ok = a.shape == () and {"i": a.dtype.kind in "iu", "f": a.dtype.kind in "fiu",
                                "b": a.dtype.kind == "b"}[sk]
        if not ok or (sk == "f" and not np.isfinite(a)):
            raise ExportError(f"{where}: field '{k}' must be a finite scalar of kind "
                              f"{sk}, got {a.dtype} {a.shape}")
        vals[k] = a.item()
    for k in _STRINGS:
        vals[k] = str(raw[k])
    if vals["schema_version"] != SCHEMA_VERSION:
        raise ExportError(f"{where}: field 'schema_version' is {vals['schema_version']}, this "
                          f"runtime reads {SCHEMA_VERSION}")
    parsed = {}
    for k in ("recovery_json", "walk_json", "sensors_json", "config_json"):
        try:
            parsed[k] = json.loads(vals[k])
        except json.JSONDecodeError:
            raise ExportError(f"{where}: field '{k}' is not valid JSON") from None
    lim = raw["recovery_limits"]
    if lim.shape != (3,) or lim.dtype.kind != "f" or not np.all(np.isfinite(lim)) \
            or np.any(lim <= 0):
        raise ExportError(f"{where}: field 'recovery_limits' must be 3 positive floats")
    for k, shape in (("leg_hip_pos", (2, 3)), ("leg_lengths", (3,))):
        a = raw[k]
        if a.shape != shape or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            raise ExportError(f"{where}: field '{k}' must be finite floats of shape {shape}")
    if np.any(raw["leg_lengths"] <= 0):
        raise ExportError(f"{where}: field 'leg_lengths' must be positive")
    edges, use, table, mlp = {}, {}, {}, None
    if kind == "table":
        edges, use = _check_table_edges(raw, vals, where)
    else:
        mlp = _check_mlp(raw, vals["mlp_n_layers"], where)
    ex = Export(table, edges, use, lim.astype(np.float32), parsed["recovery_json"],
                parsed["walk_json"], vals["walk_tau_s"], vals["walk_com_height_m"],
                vals["walk_t_step_s"], parsed["sensors_json"],
                raw["leg_hip_pos"].astype(np.float64), raw["leg_lengths"].astype(np.float64),
                vals["control_hz"],
                vals["dt_s"], parsed["config_json"], vals["robot_name"],
                vals["robot_mjcf_sha256"], kind, mlp)
    if kind == "table":
        want = ex.cells() + (N_CTRL, N_CHAN, N_IN)
        for n in TABLE_FIELDS:
            a = raw[f"table_{n}"]
            if a.shape != want or a.dtype != np.float32:
                raise ExportError(f"{where}: field 'table_{n}' has {a.dtype} {a.shape}, the "
                                  f"bin edges ask for float32 {want}")
            if not np.all(np.isfinite(a)):
                raise ExportError(f"{where}: field 'table_{n}' holds non-finite numbers")
            if n in ("deadband", "saturation") and np.any(a < 0):
                raise ExportError(f"{where}: field 'table_{n}' must be >= 0")
            ex.table[n] = a
    if robot is not None:
        name, sha = robot_desc_name(robot), mjcf_sha256(robot_mjcf(robot))
        if ex.robot_name != name:
            raise ExportError(f"{where}: field 'robot_name' is {ex.robot_name!r}, this robot "
                              f"is {name!r}")
        if ex.robot_mjcf_sha256 != sha:
            raise ExportError(f"{where}: field 'robot_mjcf_sha256' does not match "
                              f"{robot_mjcf(robot).name} (exported for another model version)")
    return ex


def _check_table_edges(raw, vals, where):
    edges = {}
    for n in ("imu", "gyro", "foot"):
        e = raw[f"table_{n}_edges"]
        if e.ndim != 1 or e.dtype.kind != "f" or not np.all(np.isfinite(e)) \
                or np.any(np.diff(e) <= 0) or np.any(e <= 0):
            raise ExportError(f"{where}: field 'table_{n}_edges' must be positive increasing "
                              f"floats")
        edges[n] = e.astype(np.float64)
    return edges, {n: bool(vals[f"table_use_{n}"]) for n in ("ws", "ps_hip", "ps_step")}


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
