"""`es.visited_only` on MJX: a trial records the table cells it read, an entry outside them
cannot change the trial's fitness, and the update leaves such entries where they were.
One tiny config with the `gpu` preset's table (288 cells), one compile for the module."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pushrec_jax.control import policy
from pushrec_jax.learn import train

# One worker takes the module (pytest-xdist --dist loadgroup): its episode compiles once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_visited')]

TABLE = [s for s in train.PRESETS["gpu"] if s.startswith("table.")]
TINY = ["env.walk=stop", 'es.learn=["ankle","hip","step"]',
        "es.candidates=2", "es.trials=4", "env.trial_s=0.5", "push.time_s=0.1",
        "es.impulse_min_ns=0.5", "es.impulse_max_ns=3.0", "es.visited_only=true"]


@pytest.fixture(scope="module")
def episode(robot):
    """One episode's inputs and trials, through the trainer's own compiled programs."""
    tr = train.Trainer(train.preset_config("quick", TABLE + TINY), robot)
    state = tr.init()
    key = train.episode_key(0, 0)
    k_ask, k_push = jax.random.split(key)
    cand = tr._ask(state, tr.hyper, k_ask)
    pushes = tr._draw(k_push, tr.cfg.es.pushes)

    def trials(candidates):
        return tr._trials(jax.device_put((candidates, state.mean), tr.replicated), pushes,
                          *tr._pairs)

    return tr, state, key, cand, trials


def _entries(tr, cell_channel):
    """(n,) bool: the flat table entries of the (cell, channel) pairs in cell_channel."""
    return np.asarray(ravel_pytree(policy.entries_of_cells(tr.cfg.table, cell_channel))[0])


def test_entries_outside_the_cells_read_cannot_change_a_trial(episode):
    tr, state, _, cand, trials = episode
    res = trials(cand)
    fit, visited = np.asarray(res.fitness), np.asarray(res.visited)
    p = tr.cfg.es.pushes
    assert visited.shape == (len(fit), int(np.prod(tr.cfg.table.cells)), 2)
    read0 = _entries(tr, visited[:p].any(0))          # candidate 0 meets pushes 0 .. p-1
    assert 0 < read0.sum() < read0.size
    rng = np.random.default_rng(0)
    garbage = rng.uniform(0.0, 0.1, read0.size).astype(np.float32)
    outside = np.asarray(cand).copy()
    outside[0, ~read0] = garbage[~read0]
    inside = np.asarray(cand).copy()
    inside[0, read0] = garbage[read0]
    fit_out = np.asarray(trials(jnp.asarray(outside)).fitness)
    fit_in = np.asarray(trials(jnp.asarray(inside)).fitness)
    np.testing.assert_array_equal(fit_out, fit)             # bit for bit
    assert np.any(fit_in[:p] != fit[:p])                    # the cells read do matter


def test_visited_only_updates_only_the_entries_read(episode):
    tr, state, key, cand, trials = episode
    visited = np.asarray(trials(cand).visited)
    c, p = tr.cfg.es.candidates, tr.cfg.es.pushes
    per_table = visited.reshape(c + 1, p, *visited.shape[1:]).any(1)
    read = _entries(tr, per_table[:c].any(0))               # read by any candidate
    new, m = tr.train_step(state, tr.hyper, key)
    moved = np.asarray(new.mean) != np.asarray(state.mean)
    assert moved.any() and not moved[~read].any()
    assert float(m.cells_visited) == pytest.approx(per_table.any(0).mean())
    assert tr.compilations() == 3
