"""Config: overrides with type checks, JSON round trip, one-line errors at config time."""

import os

import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import Config, ConfigError


def test_override_and_json_round_trip():
    cfg = config_lib.apply_overrides(Config(), ["sim.dt_s=0.001", "sim.control_hz=50"])
    assert cfg.sim.dt_s == 0.001 and cfg.sim.substeps == 20
    assert config_lib.from_json(config_lib.to_json(cfg)) == cfg


@pytest.mark.parametrize("assignment, words", [
    ("sim.dt=0.1", "unknown config key 'sim.dt'"),
    ("simulation.dt_s=0.1", "unknown config key"),
    ("sim.dt_s=fast", "expected a number"),
    ("sim", "section.field=value"),
    ("sim=1", "is a section"),
])
def test_bad_overrides_name_the_field(assignment, words):
    with pytest.raises(ConfigError) as err:
        config_lib.apply_overrides(Config(), [assignment])
    assert words in str(err.value) and "\n" not in str(err.value)


def test_control_period_must_be_whole_physics_steps():
    bad = config_lib.apply_overrides(Config(), ["sim.control_hz=70"])
    with pytest.raises(ConfigError, match="whole number of physics steps"):
        bad.validate()
    with pytest.raises(ConfigError, match="dt_s must be a positive number"):
        config_lib.apply_overrides(Config(), ["sim.dt_s=-0.002"]).validate()


@pytest.mark.parametrize("sets", [["env.trial_s=0.3"], ["env.trial_s=0.5"],
                                  ["push.time_s=2.0"], ["push.time_s=1.9995"]])
def test_the_push_must_fall_inside_the_trial(sets):
    """The push lands on a physics step before the trial's end (2 s, dt 0.002: 1,000
    steps); 1.9995 s rounds onto step 1,000, past the last."""
    with pytest.raises(ConfigError, match=r"push.time_s=.* must fall inside the trial"):
        config_lib.apply_overrides(Config(), sets).validate()
    assert config_lib.apply_overrides(Config(), ["push.time_s=1.998"]).validate()


def test_sixty_hz_robot_rate():
    """The robot's 60 Hz needs a physics step that divides 1/60 s, e.g. 1/600 s."""
    cfg = config_lib.apply_overrides(Config(), ["sim.control_hz=60", f"sim.dt_s={1 / 600}"])
    assert cfg.validate().sim.substeps == 10
    with pytest.raises(ConfigError):
        config_lib.apply_overrides(Config(), ["sim.control_hz=60"]).validate()


def test_cpu_thread_pool_guard_keeps_a_user_setting(monkeypatch):
    from pushrec_jax import jaxsetup

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true --foo")
    jaxsetup.guard_cpu_thread_pool()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true --foo"
    monkeypatch.setenv("XLA_FLAGS", "--foo")
    jaxsetup.guard_cpu_thread_pool()
    assert os.environ["XLA_FLAGS"] == "--foo " + jaxsetup.EIGEN_FLAG


@pytest.mark.parametrize("assignment, words", [
    ("ppo.num_envs=3", "must be a multiple of ppo.num_envs"),
    ("ppo.num_evals=0", "ppo.num_evals must be >= 1"),
    ("ppo.hidden=[]", "ppo.hidden must be a non-empty list"),
    ("ppo.init_std=0", "ppo.init_std must be > 0"),
    ("ppo.discounting=1.5", "ppo.discounting must be in (0, 1]"),
    ("ppo.num_timesteps=1.5", "ppo.num_timesteps: expected an integer"),
])
def test_ppo_section_is_validated_naming_the_field(assignment, words):
    with pytest.raises(ConfigError) as err:
        config_lib.apply_overrides(Config(), [assignment]).validate()
    assert words in str(err.value) and "\n" not in str(err.value)


def test_whole_numbers_written_as_floats_set_integer_fields():
    cfg = config_lib.apply_overrides(Config(), ["ppo.num_timesteps=4.104e7",
                                                "ppo.hidden=[64,64]"]).validate()
    assert cfg.ppo.num_timesteps == 41_040_000 and cfg.ppo.hidden == (64, 64)


def test_a_config_without_a_section_loads_with_its_defaults():
    """A config JSON written before a section existed (the shipped exports' have no `ppo`)
    loads, the missing section at its defaults."""
    import json
    from pathlib import Path

    from pushrec_jax.deploy import export

    d = json.loads(config_lib.to_json(config_lib.apply_overrides(Config(), ["sim.dt_s=0.004"])))
    del d["ppo"]
    cfg = config_lib.from_dict(Config, d).validate()
    assert cfg.ppo == config_lib.PPOConfig() and cfg.sim.dt_s == 0.004
    tables = Path(__file__).resolve().parent.parent / "assets" / "tables"
    for path in sorted(tables.glob("*.npz")):
        ex = export.load(path)
        assert config_lib.from_dict(Config, ex.config).validate().ppo == config_lib.PPOConfig()
