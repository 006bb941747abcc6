"""Tables tuned to one push each: how far the table family reaches, push by push.

A table trained on the ES's random pushes must answer every direction and magnitude at once.
Tuned to a single push (one direction, one magnitude, standing), it need not: whatever it
does to the other pushes is free. So the largest push that SOME table survives, searched for
push by push, is an envelope for every table of the same bins, and the gap between it and a
trained table is what better training could still win; the gap between it and a target is
what no training of this table can.

`specialise` runs one OpenES (the project's `es.openes`, Adam) per push, all in lockstep in
one jitted program per iteration (pushes x (2·pairs + 1) trials: the candidates and the
current mean). Its fitness is `alive_fitness`: 10 x the share of the trial the robot is up,
minus the mean R (paper Sec. IV.B), so a fall that comes later scores higher and the search
has a slope to climb while every candidate still falls. A push counts as survived once any
table the search tried stood through it (the candidates are real tables: any one of them is
an existence proof); `best_x` is the surviving table of the highest fitness.

One table has one standing posture: before the push the robot reads the cells of its rest
state, and their p_aux sets where it stands. `specialise(hold=...)` holds what the start
table's own trials read before their push at the start's values (found by one extra run of
the search's program, no compile of its own), so every push meets the same standing robot.

It is a search, not a proof the other way: a push no table survived in the search may still
be survivable. `capturability` gives the physics' bound to hold it against.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pushrec_jax.learn import es
from pushrec_jax.task import trial

ALIVE_WEIGHT = 10.0   # the fitness of standing through the trial, in units of mean R
                      # (as `env.fall_penalty`, the fitness a fall costs)


class Specialists(NamedTuple):
    """One search per push (leading axis P)."""

    stood: np.ndarray               # (P,) bool: some table the search tried stood
    first_iteration: np.ndarray     # (P,) int: the iteration it first did, -1 never
    stood_per_iteration: np.ndarray  # (iterations, P) int: tables that stood, of 2·pairs + 1
    best_x: np.ndarray              # (P, n): the best table that stood, else the final mean
    best_fitness: np.ndarray        # (P,): its fitness (-inf where none stood)
    final_mean: np.ndarray          # (P, n)
    held: np.ndarray                # (n,) bool: entries held at x0 (`hold`), else all False
    held_by: object                 # what `hold` was given: the start's trials' `aux`, or None


def alive_fitness(mean_r, fallen_per_tick):
    """ALIVE_WEIGHT x (share of ticks up) - mean R: higher is better, later falls better."""
    alive = 1.0 - jnp.mean(fallen_per_tick.astype(jnp.float32), axis=-1)
    return ALIVE_WEIGHT * alive - mean_r


def mjx_score(env, unravel: Callable, impulses_ns) -> Callable:
    """score(xs (P, K, n)) -> (fitness (P, K), fell (P, K), read_before_push (P, K, cells,
    2)): table xs[p, k] (flat, in `unravel`'s layout) against push p of `impulses_ns` (P, 2),
    standing, in MJX. `read_before_push` marks the (table cell, channel) pairs the trial's
    policy looked up at ticks that begin before the push lands: up to then every push's
    trial is the unpushed one, so for the start table these are the cells of its rest state
    (`specialise(hold=...)`)."""

    impulses = jnp.asarray(impulses_ns, jnp.float32)
    push_step = env.push_step()
    n_cells = int(np.prod(env.cfg.table.cells))
    before = jnp.arange(env.n_ticks) * env.substeps <= push_step       # (T,)

    def one(x, j):
        r, t = trial.run(env, unravel(x), j, push_step)
        read = t.cells[:, None, :] == jnp.arange(n_cells)[None, :, None]    # (T, cells, 2)
        rest = jnp.any(read & before[:, None, None], axis=0)
        return alive_fitness(r.mean_r, t.fallen), r.fell, rest

    def score(xs):
        return jax.vmap(lambda xx, j: jax.vmap(lambda x: one(x, j))(xx))(xs, impulses)

    return score


def specialise(score: Callable, x0, scale, lower, upper, n_pushes: int, iterations: int,
               pairs: int, sigma: float = 0.3, learning_rate: float = 0.1, key=None,
               on_iteration: Callable | None = None,
               hold: Callable | None = None) -> Specialists:
    """OpenES from x0 (n,), one search per push, `iterations` iterations of 2·`pairs`
    antithetic candidates (σ and the step in `scale` units, entries clipped to [lower,
    upper]); `score(xs (P, K, n)) -> (fitness (P, K), fell (P, K), aux)` as `mjx_score`'s
    (`aux` any arrays with those leading axes). `on_iteration(i, stood (P,), best (P,))`
    after each. A non-finite fitness counts as a fall (it never becomes `best_x`) and
    `es.tell` keeps it out of the mean.

    `hold(aux of x0's trials, leading axis P) -> (n,) bool`: first the program runs once
    with x0 among the tables (nothing of that run is kept but x0's `aux`), and the entries
    `hold` names are then held at x0 in every search (their bounds become x0)."""
    if n_pushes < 1 or iterations < 1 or pairs < 1:
        raise ValueError(f"oracle: need n_pushes, iterations and pairs >= 1, got "
                         f"{n_pushes}, {iterations}, {pairs}")
    pop = 2 * pairs
    strategy = es.make("openes", pop, "adam")
    hyper = es.ESHyper(jnp.float32(sigma), jnp.float32(learning_rate))
    x0 = jnp.asarray(x0, jnp.float32)
    n = int(x0.shape[0])
    device = jax.local_devices()[0]

    def start(lo, up):
        one = es.init(strategy, x0, hyper, scale, lo, up)
        states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_pushes,) + jnp.shape(x)), one)
        # Placed as the program's outputs are: the next call then sees the same input types
        # and runs the same program (inputs placed otherwise would compile it again).
        return jax.device_put(states, device)

    @jax.jit
    def iteration(states, k):
        keys = jax.random.split(k, n_pushes)
        cand = jax.vmap(lambda s, kk: es.ask(strategy, s, kk, hyper))(states, keys)
        xs = jnp.concatenate([cand, states.mean[:, None]], axis=1)       # (P, pop + 1, n)
        f, fell, aux = score(xs)
        fell = fell | ~jnp.isfinite(f)
        new = jax.vmap(lambda s, c, ff: es.tell(strategy, s, c, ff, hyper))(
            states, cand, f[:, :pop])
        return new, f, fell, xs, aux

    key = jax.random.PRNGKey(0) if key is None else key
    states = start(lower, upper)
    held, held_by = np.zeros(n, bool), None
    if hold is not None:
        # The current mean is the last table of every push's batch: x0 before any step.
        held_by = jax.tree.map(lambda a: np.asarray(a)[:, -1],
                               iteration(states, jax.random.fold_in(key, iterations))[4])
        held = np.asarray(hold(held_by), bool).reshape(n)
        low = jnp.broadcast_to(jnp.asarray(-jnp.inf if lower is None else lower,
                                           jnp.float32), (n,))
        high = jnp.broadcast_to(jnp.asarray(jnp.inf if upper is None else upper,
                                            jnp.float32), (n,))
        m0 = states.mean[0]            # x0 within its bounds
        states = start(jnp.where(held, m0, low), jnp.where(held, m0, high))
    best_x = np.zeros((n_pushes, n), np.float32)
    best_f = np.full(n_pushes, -np.inf)
    first = np.full(n_pushes, -1)
    counts = np.zeros((iterations, n_pushes), int)
    for i in range(iterations):
        states, f, fell, xs, _ = iteration(states, jax.random.fold_in(key, i))
        f, fell, xs = np.asarray(f, np.float64), np.asarray(fell), np.asarray(xs)
        up = ~fell
        counts[i] = up.sum(axis=1)
        masked = np.where(up, f, -np.inf)
        k = np.argmax(masked, axis=1)
        for p in range(n_pushes):
            if up[p, k[p]] and masked[p, k[p]] > best_f[p]:
                best_f[p], best_x[p] = masked[p, k[p]], xs[p, k[p]]
        first = np.where((first < 0) & (counts[i] > 0), i, first)
        if on_iteration is not None:
            on_iteration(i, counts[i], np.where(np.isfinite(best_f), best_f, np.nan))
    final = np.asarray(states.mean, np.float32)
    stood = first >= 0
    best_x = np.where(stood[:, None], best_x, final)
    return Specialists(stood, first, counts, best_x, best_f, final, held, held_by)
