"""Tables tuned to one push each (`oracle.specialise`, experiments/analysis/push_oracle.py): the search
finds what a toy score hides and nothing its bounds exclude; NaN never becomes a result; the
script refuses bad input before any compile, and end to end keeps its exports and report."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import load_script

from pushrec_jax.analysis import oracle
from pushrec_jax.deploy import export

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent

# Three pushes over a 3-number "table" in [-2, 2]: each is survived within 0.3 of its own
# target; the third's target lies outside the bounds.
TARGETS = jnp.array([[1.0, -1.0, 0.5], [-0.5, 0.5, 1.0], [3.0, 3.0, 3.0]])


def toy_score(xs):                          # (P, K, n) -> (P, K), (P, K), aux: the tables
    d = jnp.linalg.norm(xs - TARGETS[:, None], axis=-1)
    return -d**2, d > 0.3, xs


def toy_search(score=toy_score, iterations=60, calls=None, x0=(0.0, 0.0, 0.0), hold=None):
    n = 3
    return oracle.specialise(score, jnp.asarray(x0), jnp.ones(n), -2.0 * jnp.ones(n),
                             2.0 * jnp.ones(n), 3, iterations, pairs=8, sigma=0.2,
                             learning_rate=0.1, key=jax.random.PRNGKey(1),
                             on_iteration=calls, hold=hold)


def test_each_search_finds_its_own_push_and_none_outside_the_bounds():
    calls = []
    r = toy_search(calls=lambda i, stood, best: calls.append((i, stood.copy())))
    assert [c[0] for c in calls] == list(range(60))
    assert r.stood.tolist() == [True, True, False]
    # x0 = 0 lies 1.5 and 1.2 away: the search had to move to get there.
    assert r.first_iteration[0] > 0 and r.first_iteration[1] > 0 and r.first_iteration[2] == -1
    for p in (0, 1):
        assert np.linalg.norm(r.best_x[p] - np.asarray(TARGETS[p])) <= 0.3
        assert r.best_fitness[p] == pytest.approx(
            -np.sum((r.best_x[p] - np.asarray(TARGETS[p]))**2), rel=1e-5)
    assert np.isneginf(r.best_fitness[2])
    np.testing.assert_array_equal(r.best_x[2], r.final_mean[2])
    assert np.all(np.abs(r.final_mean) <= 2.0)
    # The third search pushes against the corner of the box nearest its target.
    np.testing.assert_allclose(r.final_mean[2], 2.0, atol=0.1)
    assert r.stood_per_iteration.shape == (60, 3) and r.stood_per_iteration[:, 2].sum() == 0
    assert r.stood_per_iteration.max() <= 17


def test_non_finite_fitness_is_a_fall_and_never_a_result():
    def score(xs):
        f, fell, aux = toy_score(xs)
        return jnp.where(xs[..., 0] > 0.9, jnp.nan, f), fell, aux  # NaN near push 0's target

    r = toy_search(score)
    assert np.all(np.isfinite(r.best_x)) and np.all(np.isfinite(r.final_mean))
    assert not r.stood[0] or r.best_x[0, 0] <= 0.9
    assert r.stood[1]


def test_held_entries_stay_at_the_start_and_cut_off_what_needs_them():
    """`hold` sees the start's own trials (here its aux is the table itself) and the entry it
    names keeps x0's value: push 0's target shares that value and is found, push 1's lies
    1.5 away along it and is not, though it is without the hold. One program throughout."""
    from conftest import programs_of

    seen = []

    def hold(aux):
        seen.append(np.asarray(aux))
        return np.array([True, False, False])

    x0 = (1.0, 0.0, 0.0)
    with programs_of("iteration") as programs:
        r = toy_search(x0=x0, hold=hold)
    assert len(programs) == 1, programs
    assert len(seen) == 1 and seen[0].shape == (3, 3)
    np.testing.assert_array_equal(seen[0], np.broadcast_to(x0, (3, 3)))
    np.testing.assert_array_equal(r.held, [True, False, False])
    np.testing.assert_array_equal(r.held_by, seen[0])
    assert r.stood.tolist() == [True, False, False]
    assert np.all(r.best_x[:, 0] == 1.0) and np.all(r.final_mean[:, 0] == 1.0)
    assert np.any(r.final_mean[:, 1:] != 0.0)
    free = toy_search(x0=x0)
    assert free.stood.tolist() == [True, True, False] and not free.held.any()
    assert free.held_by is None


def test_bad_arguments_of_specialise():
    with pytest.raises(ValueError, match="pairs"):
        oracle.specialise(toy_score, jnp.zeros(3), None, None, None, 3, 1, 0)


def test_alive_fitness_prefers_a_later_fall():
    fallen = jnp.array([[0, 0, 1, 1], [0, 0, 0, 1], [0, 0, 0, 0]], bool)
    f = np.asarray(oracle.alive_fitness(jnp.array([0.1, 0.1, 0.1]), fallen))
    np.testing.assert_allclose(f, [4.9, 7.4, 9.9], rtol=1e-6)


def _run(*args):
    return subprocess.run([sys.executable, str(ROOT / "experiments" / "analysis" / "push_oracle.py"), *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("args, words", [
    (["--pushes", "0@"], "DEG@NS"),
    (["--pushes", "x@1"], "DEG@NS"),
    (["--pushes", "0@-1"], "magnitude > 0"),
    (["--pushes", "0@1,0@1"], "twice"),
    (["--pushes", "0@1", "--iterations", "0"], "--iterations"),
    (["--pushes", "0@1", "--pairs", "0"], "--pairs"),
    (["--pushes", "0@1", "--sigma", "0"], "--sigma"),
    (["--pushes", "0@1", "--params", "missing.npz"], "missing.npz"),
    (["--pushes", "0@1", "--set", "es.nope=1"], "es.nope"),
    (["--pushes", "0@1", "--mujoco", "--mujoco-dt", "0.0007"], "--mujoco-dt 0.0007"),
    (["--pushes", "0@1", "--mujoco", "--ladder=-1,0"], "--ladder"),
    (["--pushes", "0@1", "--ladder", "a"], "--ladder"),
    (["--pushes", "0@1", "--params", "default"], "--free-rest"),
])
def test_bad_input_exits_2_with_one_line(args, words, tmp_path, capsys):
    """In process, through the script's own `parse` (what its `main` runs first)."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        load_script("analysis/push_oracle").parse([*args, "--out", str(out)])
    err = capsys.readouterr().err
    assert stop.value.code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("push_oracle:")]
    assert len(lines) == 1 and words in lines[0], err
    assert not out.exists()        # refused before anything was written


def test_cli_out_that_cannot_be_written(tmp_path):
    """The command line itself: exit code 2 and one line, before JAX compiles anything."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _run("--pushes", "0@1", "--out", str(blocker / "run"))
    assert r.returncode == 2 and "--out" in r.stderr and r.stderr.strip().count("\n") == 0


def test_script_end_to_end_in_mjx_and_mujoco_c(tmp_path, capsys):
    """The hand-tuned table (its cells split by walk state) from behind at 0.6 N*s stands at
    once (the search's mean is among the tables tried) and in MuJoCo C along the ladder;
    3 N*s sideways no table of two iterations stands, and it gets no replay."""
    from conftest import programs_of

    mod = load_script("analysis/push_oracle")
    out = tmp_path / "run"
    with programs_of("iteration") as programs:
        assert mod.main(["--params", "default", "--pushes", "0@0.6,90@3", "--iterations", "2",
                         "--pairs", "1", "--set", "table.use_ws=true",
                         "--set", "sim.dt_s=0.004", "--set", "env.trial_s=1.0",
                         "--set", "push.time_s=0.2", "--mujoco", "--out", str(out),
                         "--json"]) == 0
    # One program: the run that finds the rest cells and both iterations.
    assert len(programs) == 1, programs
    rep = json.loads(capsys.readouterr().out)
    behind, side = rep["pushes"]
    assert behind["stood"] and behind["first_iteration"] == 0 and behind["stood_max"] >= 1
    assert behind["mujoco"] == {"0.4": True, "0.5": True, "0.6": True, "0.7": True}
    assert not side["stood"] and side["first_iteration"] == -1 and "mujoco" not in side
    assert side["best_fitness"] is None
    assert rep["envelope_ns"] == {"0": 0.6, "90": None}
    assert rep["envelope_ns_mujoco"] == {"0": 0.7, "90": None}
    assert rep["tables_per_push"] == 6 and rep["dt_s"] == 0.004
    # The cells read standing before the push are held: the best tables keep the start's
    # (the hand-tuned) entries there, the posture every push meets, and move others.
    from pushrec_jax import config as config_lib
    from pushrec_jax.control import policy
    spec = config_lib.apply_overrides(config_lib.Config(), ["table.use_ws=true"]).table
    assert rep["rest_held"] is True and rep["rest_cells"]
    read = np.zeros((int(np.prod(spec.cells)), 2), bool)
    read[tuple(np.asarray(rep["rest_cells"]).T)] = True
    held = np.asarray(jax.flatten_util.ravel_pytree(policy.entries_of_cells(spec, read))[0]) > 0
    assert rep["rest_entries_held"] == int(held.sum()) > 0
    default = np.asarray(jax.flatten_util.ravel_pytree(policy.default_table(spec))[0])
    side_x = np.asarray(jax.flatten_util.ravel_pytree(export.table_params(
        export.load(out / "oracle_90deg_3ns.npz")))[0])         # the final mean: it moved
    np.testing.assert_array_equal(side_x[held], default[held])
    assert np.any(side_x[~held] != default[~held])
    for row, name in ((behind, "oracle_0deg_0.6ns.npz"), (side, "oracle_90deg_3ns.npz")):
        assert row["export"] == str(out / name)
        ex = export.load(out / name)
        assert ex.policy_kind == "table" and ex.config["push"]["time_s"] == 0.2
    saved = json.loads((out / "oracle.json").read_text())
    assert saved == {k: v for k, v in rep.items() if k != "out"}
    assert not list(out.glob(".*.tmp"))
