"""experiments/analysis/region_bound.py: its draws and its bound (no physics), and its bad input."""

import numpy as np
import pytest
from conftest import load_script

from pushrec_jax.task import trial


@pytest.fixture(scope="module")
def rb():
    return load_script("analysis/region_bound")


def test_draws_keep_the_start_and_the_bounds_and_cycle_sigma(rb):
    n, dim = 301, 2000
    x0 = np.linspace(-1.0, 1.0, dim).astype(np.float32)
    scale = np.full(dim, 2.0, np.float32)
    inf = np.full(dim, np.inf, np.float32)
    free = rb.draws(x0, scale, -inf, inf, (0.1, 1.0), n, seed=3)
    assert free.shape == (n, dim) and free.dtype == np.float32
    np.testing.assert_array_equal(free[0], x0)                   # the start, untouched
    # Draws 1, 3, 5, ... take sigma 0.1, draws 2, 4, ... 1.0: the spread is sigma * scale.
    assert np.std(free[1::2] - x0) == pytest.approx(0.2, rel=0.02)
    assert np.std(free[2::2] - x0) == pytest.approx(2.0, rel=0.02)
    np.testing.assert_array_equal(free, rb.draws(x0, scale, -inf, inf, (0.1, 1.0), n, seed=3))
    assert not np.array_equal(free, rb.draws(x0, scale, -inf, inf, (0.1, 1.0), n, seed=4))
    lo, hi = np.full(dim, -0.5, np.float32), np.full(dim, 0.5, np.float32)
    assert rb.draw_sigmas((0.1, 1.0), 5).tolist() == [0.0, 0.1, 1.0, 0.1, 1.0]
    held = rb.draws(np.zeros(dim), scale, lo, hi, (1.0,), 50, seed=0)
    assert held.min() == -0.5 and held.max() == 0.5              # clipped, and reached


def test_bound_takes_the_best_candidate_per_direction(rb):
    dirs = (0.0, 90.0, 180.0, 270.0)
    ladder = (1.6, 2.0, 2.4)
    s = np.zeros((3, 1, 4, 3), bool)                 # candidates, phases, directions, ladder
    s[0, 0, :, 0] = True                             # the start: 1.6 all round
    s[1, 0, 0, :] = True                             # 2.4 from behind ...
    s[1, 0, 1, 2] = True                             # ... and 2.4 at 90 after falling at 1.6
    s[2, 0, :, :2] = True                            # 2.0 all round: the best single table
    out = rb.bound(dirs, ladder, s)
    assert out["any_ns"] == [2.4, 2.4, 2.0, 2.0]     # no first-fall rule across candidates
    assert out["any_area_ns2"] == pytest.approx(
        float(trial.region_area(dirs, [2.4, 2.4, 2.0, 2.0])), abs=1e-4)
    # with each candidate's first fall: 2.4 from behind (candidate 1), 2.0 elsewhere (2)
    assert out["per_direction_ns"] == [2.4, 2.0, 2.0, 2.0]
    assert out["per_direction_area_ns2"] == pytest.approx(
        float(trial.region_area(dirs, [2.4, 2.0, 2.0, 2.0])), abs=1e-4)
    assert out["best"]["candidate"] == 2
    assert out["best"]["max_impulse_ns"] == [2.0, 2.0, 2.0, 2.0]
    assert out["best"]["area_ns2"] == pytest.approx(float(trial.region_area(dirs, [2.0] * 4)))
    assert out["start"]["max_impulse_ns"] == [1.6] * 4
    # candidate 1 falls at 1.6 at 90 degrees: its ladder radius there is 0
    radii = trial.largest_survived(ladder, s)
    assert radii[1, 0].tolist() == [2.4, 0.0, 0.0, 0.0]
    assert out["any_area_ns2"] >= float(trial.region_area(dirs, radii).max())
    assert out["survivors"] == [[3, 2, 1], [2, 1, 1], [2, 1, 0], [2, 1, 0]]


def test_bound_over_walk_phases_takes_the_worst_phase_per_direction(rb):
    s = np.ones((2, 2, 3, 2), bool)
    s[:, 1, 0, 1] = False                            # phase 1 loses the top step at 0 degrees
    out = rb.bound((0.0, 120.0, 240.0), (1.0, 2.0), s)
    assert out["any_ns"] == [1.0, 2.0, 2.0]
    assert out["survivors"][0] == [2, 0]             # survived at every phase


@pytest.mark.parametrize("argv, message", [
    (["--ladder", "2.0,1.6"], "--ladder must increase"),
    (["--ladder", "1.6,x"], "--ladder takes comma-separated numbers"),
    (["--sigma", "0,1"], "--sigma takes positive numbers"),
    (["--candidates", "0"], "--candidates must be >= 1"),
    (["--batch", "0"], "--batch must be >= 1"),
    (["--directions", "2"], "--directions must be >= 3"),
    (["--params", "/no/such/table.npz"], "/no/such/table.npz"),
    (["--set", "walk.nope=1"], "unknown config key 'walk.nope'"),
    (["--save-best", "/no/such/dir/best.npz"], "--save-best /no/such/dir/best.npz: no such folder"),
    (["--figure", "/no/such/dir/b.png"], "--figure /no/such/dir/b.png: no such folder"),
    (["--save-survived", "/no/such/dir/s.npz"], "--save-survived /no/such/dir/s.npz: no such"),
    (["--target-ns2", "-1"], "--target-ns2 must be a positive area"),
])
def test_bad_input_exits_2_with_one_line(rb, argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        rb.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_figure_draws_the_start_the_bounds_and_the_target(rb, tmp_path):
    dirs = [0.0, 90.0, 180.0, 270.0]
    s = np.ones((2, 1, 4, 2), bool)
    report = {"table": "assets/tables/walking_and_standing.npz", "walk": "stop", "dt_s": 0.002,
              "candidates": 2, **rb.bound(dirs, (1.6, 2.0), s)}
    out = tmp_path / "bound.png"
    rb.figure(out, dirs, report, target_ns2=8.0)
    assert out.stat().st_size > 10_000
