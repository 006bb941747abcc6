"""The ES trainer's presets and the checks of its config that need no JAX (`train_es.py`
checks its arguments with these in its first second; `train` re-exports them).

Presets (`PRESETS`) are lists of `--set` overrides on the default `Config`:
`quick` (a 2-core CPU in minutes; pushed walking forward, the ankle learned), `paper`
(20 trials x 100 episodes), `gpu` (thousands of trials per episode on one accelerator).
"""

from __future__ import annotations

from pushrec_jax import config as config_lib
from pushrec_jax.config import Config, ConfigError, TableSpec
from pushrec_jax.deploy import export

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
