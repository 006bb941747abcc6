"""Shared fixtures: one robot, one compiled MJX rollout per test run, JAX's persistent cache;
the test tiers (`unit` unless `slow`) and the order of the work units over two workers."""

# isort: off
import pushrec_jax  # noqa: F401  (first: it guards XLA's CPU thread pool before JAX starts)
# isort: on

import contextlib
import importlib.util
from pathlib import Path

import jax
import pytest

from pushrec_jax.jaxsetup import enable_compilation_cache
from pushrec_jax.sim import robot as robot_lib

enable_compilation_cache()


@pytest.fixture(scope="session")
def robot():
    return robot_lib.load()


@pytest.fixture(scope="session")
def spec(robot):
    return robot.spec


def load_script(name: str):
    """experiments/NAME.py (NAME may name a sub-folder: "analysis/step_reach") as a module
    (its `main(argv)`, `parse` and helpers), not run."""
    path = Path(__file__).resolve().parent.parent / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(Path(name).name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@contextlib.contextmanager
def _events(event: str, fun_name: str):
    seen = []

    def listener(ev, secs, **kw):
        if ev == event and kw.get("fun_name") == fun_name:
            seen.append(secs)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def programs_of(fun_name: str):
    """Yields a list that gets one entry per program JAX lowers for the jitted function
    `fun_name` inside the block, whether XLA then compiles it or the persistent cache hands
    it over. (A second program can come with no second trace: the same jaxpr on inputs
    placed otherwise.)"""
    return _events("/jax/core/compile/jaxpr_to_mlir_module_duration", f"jit({fun_name})")


def traces_of(fun_name: str):
    """Yields a list that gets one entry per trace of the function `fun_name` to a jaxpr
    inside the block (`jax.jit`, `jax.eval_shape`, ...)."""
    return _events("/jax/core/compile/jaxpr_trace_duration", fun_name)


CHUNK = 250  # physics steps per compiled MJX chunk (0.5 s at dt 0.002)


@pytest.fixture(scope="session")
def mjx_chunk(robot):
    """One compiled MJX rollout of CHUNK servo steps holding the stand pose.

    (data, impulse_ns (2,), push_step) -> (data, (qpos, torso xpos, torso xmat, sole xpos)),
    the impulse delivered at step `push_step` of the chunk (-1: none). Shared by every MJX
    test that stands or pushes (their xdist group "mjx_chunk" keeps them on one worker),
    so MJX compiles once per test run.
    """
    import jax.numpy as jnp

    from pushrec_jax.sim import physics

    spec, model = robot.spec, robot.mjx_model
    q_target = jnp.asarray(spec.q_stand, jnp.float32)

    def body(carry, i):
        data, impulse, push_step = carry
        imp = jnp.where(i == push_step, impulse, 0.0)
        data = physics.mjx_step(model, spec, data, q_target, 1.0, imp)
        out = (data.qpos, data.xpos[spec.torso_body_id], data.xmat[spec.torso_body_id],
               data.site_xpos[spec.sole_site_ids])
        return (data, impulse, push_step), out

    @jax.jit
    def chunk(data, impulse, push_step):
        (data, _, _), trace = jax.lax.scan(
            body, (data, jnp.asarray(impulse, jnp.float32), push_step), jnp.arange(CHUNK))
        return data, trace

    return chunk


WALK_TICKS = 500  # 10 s at 50 Hz: every closed-loop walk test uses this horizon


@pytest.fixture(scope="session")
def walk_cfg():
    from pushrec_jax import config as config_lib

    return config_lib.Config()


@pytest.fixture(scope="session")
def walk_params(walk_cfg, spec):
    from pushrec_jax.control import walk

    return walk.walk_params(walk_cfg.walk, spec)


@pytest.fixture(scope="session")
def walk_batch(robot, walk_cfg):
    """One compiled MJX closed-loop walk, vmapped over per-world commands and inputs.

    (params, commands (B, T), inputs (B, T)) -> Trace (B, T, ...). Compiled once per
    batch size; every walk test of the run shares it.
    """
    from pushrec_jax.control import rollout

    return rollout.make_mjx_walks(robot, walk_cfg)


# Longest first over the two workers of `make test` (pytest-xdist `--dist loadgroup`, one
# work unit at a time: an `xdist_group` or else one test), so that no long unit starts
# last while the other worker has nothing left. The seconds are each unit's in a fresh-clone
# run (`--durations`, summed over a group); a unit not named here costs seconds and keeps
# its place in collection order, after these. The Makefile passes
# `--no-loadscope-reorder`: by default xdist puts the groups with the most tests first.
UNIT_SECONDS = {
    "test_ppo": 540,
    "notebook_regions": 400,   # notebooks 02 and 04 (tests/test_notebooks.py: SHARES)
    "test_env": 240,
    "test_walk_sim": 220,      # with notebook 01
    "test_train": 200,
    "tests/test_notebooks.py::test_runs_top_to_bottom[03_training_sweeps]": 140,
    "tests/test_sharding.py::test_four_devices_train_like_one": 123,
    "tests/test_evaluate_mujoco.py::test_tiny_grid_in_both_engines": 102,
    "tests/test_evaluate_mujoco.py::test_mlp_export_in_both_engines": 85,
    "tests/test_evaluate_mujoco.py::test_the_state_step_mode_in_both_engines": 150,
    "tests/test_oracle.py::test_script_end_to_end_in_mjx_and_mujoco_c": 66,
    "tests/test_randomize.py::test_randomised_trials_differ_and_stay_finite": 62,
    "tests/test_runtime.py::test_runtime_replays_recorded_trials": 56,
    "test_visited": 55,
    "test_robots_train": 60,
    "test_train_robot": 370,
    "test_distributed": 240,
}


def work_unit(item) -> str:
    """What xdist's loadgroup hands a worker whole: the item's group, else the item."""
    mark = item.get_closest_marker("xdist_group")
    if mark is not None:
        return mark.args[0] if mark.args else mark.kwargs.get("name", item.nodeid)
    return item.nodeid


def pytest_collection_modifyitems(config, items):
    # One tier per test: `slow` where the test or its module says so, else `unit`.
    for item in items:
        if item.get_closest_marker("slow") is None:
            item.add_marker(pytest.mark.unit)
    # On the whole suite, a name here that matches no unit is a renamed or removed test:
    # say so, rather than let the order go stale.
    whole = (not config.option.keyword and not config.option.markexpr
             and [Path(a).resolve() for a in config.args] == [Path(__file__).resolve().parent])
    stale = sorted(set(UNIT_SECONDS) - {work_unit(item) for item in items})
    if whole and stale:
        raise pytest.UsageError(f"tests/conftest.py: UNIT_SECONDS names {stale[0]!r}, which is "
                                f"no test or xdist group of the suite")
    items.sort(key=lambda item: -UNIT_SECONDS.get(work_unit(item), 0))   # stable
