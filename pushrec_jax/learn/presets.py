"""The ES trainer's presets and the checks of its config that need no JAX (`train_es.py`
checks its arguments with these in its first second; `train` re-exports them), and the
robot a command runs (every CLI in experiments/ chooses it here).

Presets (`PRESETS`) are lists of `--set` overrides on the default `Config`:
`quick` (a 2-core CPU in minutes; pushed walking forward, the ankle learned), `paper`
(20 trials x 100 episodes), `gpu` (thousands of trials per episode on one accelerator),
`robot` (the robot's table, standing and walking, in one GPU run).

The robot (`Config.robot`): `--robot NAME|PATH` on a command is the key `--set robot=...`
applied after the preset, before the other `--set`s (no preset names a robot); giving both
with two robots is refused. A command that reads an export (or goes on from a run folder)
runs the robot that export (run) was made for unless the command line names one; naming
another is refused in one line (`export_robot`, `run_robot`). With neither, DARwIn-HP. A
robot that does not load (an unknown name, a broken description or MJCF) is refused with
`sim.robot`'s one line, as a ConfigError, before JAX starts (`load_robot`: MuJoCo C only).
"""

from __future__ import annotations

import json
from pathlib import Path

from pushrec_jax import config as config_lib
from pushrec_jax.config import Config, ConfigError, TableSpec
from pushrec_jax.deploy import export
from pushrec_jax.sim import robot as robot_lib

PRESETS: dict[str, list[str]] = {
    # A real improvement on a 2-core CPU in under 10 minutes: the paper's small table and
    # optimiser, a few pushes per candidate so the comparison is not one push's luck.
    # Pushed while walking forward at 0.12 m/s, where the hand-tuned start is weakest, and
    # learning the ankle (p_aux: continuous, no threshold to cross) from it: standing, no
    # variant beat the start at this budget (docs/FINDINGS.md: small budgets). Pushes in
    # 1.0-2.0 N s; the region to 2.0 N s at 0.25 N s (no table survives more walking).
    "quick": ["es.algorithm=kohl_stone", "es.candidates=16", "es.trials=64",
              "es.sigma=0.3", "es.learning_rate=0.5", "es.impulse_min_ns=1.0",
              "es.impulse_max_ns=2.0", "env.walk=forward", 'es.learn=["ankle"]',
              "train.episodes=30", "train.checkpoint_every=5", "train.region_max_ns=2.0",
              "train.region_magnitudes=8"],
    # The paper's budget: 20 trials per episode, 100 episodes, its optimiser.
    "paper": ["es.algorithm=kohl_stone", "es.candidates=20", "es.trials=20",
              "es.sigma=0.3", "es.learning_rate=0.5", "train.episodes=100"],
    # Thousands of trials per episode on one accelerator: OpenES, the large table.
    # dt 0.004 s (5 physics steps a tick): half the physics of 0.002 for the 3-minute
    # budget; the standing region of none / default moves 0.00 / -0.55 N^2 s^2 (one grid
    # step in 3 of 16 directions, docs/PERFORMANCE.md), and compare.py scores at 0.002.
    "gpu": ["sim.dt_s=0.004", "table.imu_edges=[0.05,0.15]", "table.gyro_edges=[0.5,1.5]",
            "table.foot_edges=[0.05]", "table.use_ws=true", "table.use_ps_hip=true",
            "table.use_ps_step=true", "es.algorithm=openes", "es.candidates=512",
            "es.trials=4096", "es.sigma=0.2", "es.learning_rate=0.05",
            "es.optimizer=adam", "train.episodes=100", "train.region_magnitudes=20"],
    # The robot's table in one run on one GPU: the gpu preset's table and optimiser, from
    # the hand-tuned table, pushed standing and walking forward in every episode (env.walk=
    # mixed, 40 % of the pushes standing), 16,384 trials an episode (32 pushes for each of
    # 512 candidates), Adam at half of sigma (the OpenES ratio), trained at dt 0.004 for
    # 450 s of wall time (compile included) and handed over by its region at the scoring
    # dt 0.002 (standing + walking, the 16 x 15 grid), validated every 10 episodes; the
    # handed-over table is then scored in MuJoCo C at dt 0.0005, the reference engine (one
    # process per walk phase, on the host's cores), with XLA's deterministic GPU ops (the
    # same seed, the same table). docs/RESULTS.md: its runs. On the CPU,
    # shrink it: --preset robot --set es.candidates=8 --set es.trials=32 --set
    # train.episodes=2 --set train.checkpoint_every=1 --set train.region_magnitudes=4
    # --set train.region_phases=1 (tests/test_train_robot.py).
    "robot": ["sim.dt_s=0.004", "table.imu_edges=[0.05,0.15]", "table.gyro_edges=[0.5,1.5]",
              "table.foot_edges=[0.05]", "table.use_ws=true", "table.use_ps_hip=true",
              "table.use_ps_step=true", "es.algorithm=openes", "es.candidates=512",
              "es.trials=16384", "es.sigma=0.2", "es.learning_rate=0.1", "es.optimizer=adam",
              "env.walk=mixed", "env.stand_share=0.4", "train.episodes=1000",
              "train.time_budget_s=450", "train.checkpoint_every=10",
              "train.validation=region", "train.validation_dt_s=0.002",
              "train.region_magnitudes=15", "train.mujoco_dt_s=0.0005",
              "train.deterministic_gpu=true"],
}

def preset_config(name: str, overrides: list[str] = (), base: Config | None = None) -> Config:
    """The preset's `Config` with `overrides` applied after it; validated."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    cfg = config_lib.apply_overrides(base or Config(), PRESETS[name])
    cfg = config_lib.apply_overrides(cfg, list(overrides)).validate()
    check_init(cfg)
    return cfg


def check_init(cfg: Config) -> None:
    """A `train.init` export must exist and fit `cfg.table` (one line, before any compile)."""
    if cfg.train.init not in ("default", "zeros"):
        init_table_spec(cfg.train.init, cfg.table)


def init_table_spec(path: str, table: TableSpec) -> TableSpec:
    """Check that `path` (train.init) is a table export whose bins are `table`'s.

    Not part of `Config.validate`: an export's config names the file it started from, and
    the export must load where that file is not (the robot, another checkout)."""
    try:
        ex = export.load(path)
        if ex.policy_kind != "table":
            raise export.ExportError(f"policy_kind is {ex.policy_kind!r}, not 'table'")
    except export.ExportError as err:
        raise ConfigError(f"train.init={path}: {err}") from None
    spec = export.table_spec(ex)
    if spec != table:
        what = (f"cells {ex.cells()}, this config's {table.cells}" if ex.cells() != table.cells
                else "other bin edges than this config's table")
        raise ConfigError(f"train.init={path}: its table has {what}; set table.* to match "
                          f"(the gpu preset's table for the large exports)")
    return spec


# --- the robot a command runs ------------------------------------------------------------

DEFAULT_ROBOT = Config().robot
ROBOT_HELP = (f"the robot: a name in assets/robots/ ({', '.join(robot_lib.robot_names())}) or "
              f"a robot.json or its folder; the same key as --set robot=... (default: the "
              f"robot of the export or run read, else {DEFAULT_ROBOT})")


def add_robot_arg(parser, help: str = ROBOT_HELP) -> None:
    """`--robot NAME|PATH` on an argparse parser (`given_robot` reads it)."""
    parser.add_argument("--robot", default=None, metavar="NAME|PATH", help=help)


def given_robot(flag: str | None, sets=()) -> str | None:
    """The robot a command line names: `--robot` (`flag`), else the last `--set robot=...`
    of `sets`; None when it names none. Both, naming two robots: ConfigError."""
    named = [v.strip() for k, sep, v in (str(s).partition("=") for s in sets)
             if sep and k.strip() == "robot"]
    if flag is not None and named and named[-1] != flag:
        raise ConfigError(f"--robot {flag} and --set robot={named[-1]} name two robots: "
                          f"give one")
    return flag if flag is not None else (named[-1] if named else None)


def robot_sets(robot: str | None) -> list[str]:
    """The `--set` override that `--robot robot` stands for ([] for None)."""
    return [] if robot is None else [f"robot={robot}"]


def load_robot(robot: str, dt_s: float | None = None,
               leg_contacts: bool = False) -> robot_lib.Robot:
    """`sim.robot.load(robot, dt_s, leg_contacts)` (MuJoCo C: no JAX); its RobotError (an
    unknown robot, a broken description or model: one line) as a ConfigError."""
    try:
        return robot_lib.load(robot, dt_s=dt_s, leg_contacts=leg_contacts)
    except robot_lib.RobotError as err:
        raise ConfigError(str(err)) from None


def _identity(robot: str):
    """(name, MJCF path) of `robot`'s description; None when it does not resolve."""
    try:
        d = robot_lib.description(robot)
    except robot_lib.RobotError:
        return None
    return d.name, Path(d.mjcf).resolve()


def same_robot(a: str, b: str) -> bool:
    """Whether two `Config.robot` values name one robot: the same text, or descriptions of
    one name over one MJCF file ("op3" and "assets/robots/op3")."""
    if a == b:
        return True
    ia, ib = _identity(a), _identity(b)
    return ia is not None and ia == ib


def robot_tag(robot: str) -> str:
    """A short name for `robot` in folder names: a shipped robot's name, else the name of
    the folder holding its robot.json (or the file's stem). The Makefile's ROBOT_TAG is
    the same rule."""
    p = Path(str(robot).rstrip("/"))
    if p.name == robot_lib.DESCRIPTION_FILE:
        p = p.parent
    return p.stem if p.suffix == ".json" else p.name


def default_out(prefix: str, robot: str) -> str:
    """runs/PREFIX for DARwIn-HP, runs/PREFIX_TAG for another robot (`robot_tag`)."""
    tag = robot_tag(robot)
    return f"runs/{prefix}" if tag == DEFAULT_ROBOT else f"runs/{prefix}_{tag}"


def export_robot(ex: export.Export, what: str, given: str | None) -> str:
    """The robot to run export `ex` on (`what` names it in messages, e.g. "--params X.npz"):
    with no robot `given`, the export's own (`export.robot_of`; a robot.json path that is not
    on this machine: the shipped robot of its name); else `given`, when it is the robot the
    export was made for. ConfigError (one line, naming both) otherwise."""
    if given is None:
        own = export.robot_of(ex)
        if _identity(own) is None and ex.robot_name in robot_lib.robot_names():
            return ex.robot_name
        return own
    try:
        name = robot_lib.description(given).name
    except robot_lib.RobotError as err:
        raise ConfigError(str(err)) from None
    if name != ex.robot_name:
        raise ConfigError(f"{what} was exported for robot {ex.robot_name!r}, not {given!r} "
                          f"(leave out --robot to run it on {ex.robot_name})")
    return given


def check_export(path: str, robot: robot_lib.Robot, what: str = "") -> export.Export:
    """`export.load(path, robot)`: the export read and checked against the loaded robot's
    name and MJCF hash (ExportError, one line; prefixed with `what`, e.g. "train.init=X",
    as a ConfigError)."""
    if not what:
        return export.load(path, robot)
    try:
        return export.load(path, robot)
    except export.ExportError as err:
        raise ConfigError(f"{what}: {err}") from None


def run_robot(out, given: str | None, flag: str = "--resume") -> str | None:
    """The robot to go on with the run in folder `out` (`flag` goes on from it): with no
    robot `given`, the one its config.json names (a config from before robots were chosen:
    DARwIn-HP; no readable config.json: None, the caller's default); else `given` when it
    is that robot. ConfigError (one line, naming both) when it is another."""
    try:
        data = json.loads((Path(out) / "config.json").read_text())
    except (OSError, ValueError):
        return given
    if not isinstance(data, dict):
        return given
    theirs = str(data.get("robot", DEFAULT_ROBOT))
    if given is None or same_robot(theirs, given):
        return theirs
    raise ConfigError(f"{flag}: {out} holds a run of robot {theirs!r}, not {given!r}; go "
                      f"on with --robot {theirs}, or use a new --out")
