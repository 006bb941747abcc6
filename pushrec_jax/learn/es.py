"""Evolution strategies over a flat parameter vector: Kohl & Stone's policy gradient, OpenES.

Both are pure `init / ask / tell` functions. A `Strategy` holds the structural choices
(algorithm, population size, optax transformation): it is static. `ESHyper` holds the numbers
(σ, learning rate): they are traced, so a `jax.vmap` over them works and changing them never
recompiles. Fitness is HIGHER IS BETTER everywhere (the trial's -(mean R) - penalty·fell).

Units. The mean x is kept in parameter units, clipped to [lower, upper]. Both algorithms work
in normalised coordinates z = x / scale, `scale` (n,) being each parameter's unit (e.g. 0.03 m
for a p_aux punch, 1 rad/s for a gyro deadband), so one σ and one learning rate fit
parameters of different units. σ and the step are in z units.

kohl_stone (Kohl & Stone 2004, "Policy gradient RL for fast quadrupedal locomotion").
Each candidate moves every parameter by s·ε_n, s uniform in {-1, 0, +1}, ε_n = σ·scale_n.
Per parameter n, with Avg-, Avg0, Avg+ the mean fitness of the candidates with s = -1, 0, +1:

    A_n = 0                  if Avg0 > Avg+ and Avg0 > Avg-
          Avg+ - Avg-        otherwise,

and the ascent direction in z is A / |A|: the optax step (sgd: learning_rate = the paper's η)
has a fixed length whatever the fitness scale. A parameter whose - or + group is empty (too
small a population, or the mean on a bound) uses the one-sided 2·(Avg+ - Avg0) or
2·(Avg0 - Avg-), kept only when it points inward; with two groups empty, A_n = 0.

openes (Salimans et al. 2017). Antithetic pairs ±ε_i, ε_i ~ N(0, I), candidates
x + σ·scale·ε_i; with w_i the centred ranks of the fitness in [-0.5, 0.5],

    g = Σ_i w_i ε_i / (pop_size · σ)            (ascent, z units)

Both hand -ascent to the optax transformation (a minimiser): the one place the sign flips.

Visited entries (`tell(..., visited=)`). A table entry a candidate's trials never read
cannot have changed that candidate's fitness, so its perturbation there is pure noise in
the estimate. Whether a trial reads a cell depends only on what happened before it first
did, so on nothing that cell holds: leaving such (candidate, entry) pairs out removes noise
without biasing the estimate (up to the O(1/pop_size) coupling of the ranks). With
`visited` (pop_size, n) in {0, 1}: openes sums w_i ε_i over the candidates that read entry
n only; kohl_stone forms its three groups from them only, so an entry no candidate read has
A_n = 0. The update is lazy: an entry no candidate read neither moves nor changes its
optimiser moments. Kohl-Stone's step A / |A| then spreads its fixed length over the entries
read, so each takes a longer step than with every entry counted. The tables of `train.py`
pass the cells the trials read (`es.visited_only`).

NaN safety: a non-finite fitness counts as worse than every finite one in its batch; with no
finite fitness, no usable direction, or a non-finite result, `tell` keeps the mean and the
optimiser state (only `generation` advances). NaN never reaches `state.mean`.

Example (jit with the Strategy closed over; hyper traced):

    strat = es.make("kohl_stone", pop_size=20)
    hyper = es.default_hyper("kohl_stone")
    state = es.init(strat, x0, hyper, scale=unit, lower=lo, upper=hi)
    ask = jax.jit(functools.partial(es.ask, strat))
    tell = jax.jit(functools.partial(es.tell, strat))
    for g in range(100):
        cand = ask(state, jax.random.fold_in(key, g), hyper)      # (20, n)
        state = tell(state, cand, jax.vmap(trial_fitness)(cand), hyper)
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

KINDS = ("kohl_stone", "openes")
OPTIMIZERS = ("sgd", "adam")


class ESHyper(NamedTuple):
    """Traced numbers."""

    sigma: jnp.ndarray          # perturbation size, z units (KS: ε / scale; OpenES: σ)
    learning_rate: jnp.ndarray  # step size of the optax transformation, z units


class ESState(NamedTuple):
    mean: jnp.ndarray           # (n,) current solution, parameter units, within [lower, upper]
    opt_state: optax.OptState
    generation: jnp.ndarray     # int32 scalar: number of `tell`s
    scale: jnp.ndarray          # (n,) > 0: each parameter's unit
    lower: jnp.ndarray          # (n,) may be -inf
    upper: jnp.ndarray          # (n,) may be +inf


@dataclasses.dataclass(frozen=True)
class Strategy:
    """Static: hashable, safe as a jit static argument or closure. Build it with `make`."""

    kind: str                   # "kohl_stone" or "openes"
    pop_size: int               # candidates per generation (openes: even, antithetic pairs)
    optimizer: str = "sgd"      # optax transformation used by `tell`: "sgd" or "adam"


def make(kind: str, pop_size: int, optimizer: str = "sgd") -> Strategy:
    """A validated `Strategy`; ValueError names the bad field in one line."""
    if kind not in KINDS:
        raise ValueError(f"es.kind must be one of {KINDS}, got {kind!r}")
    if not isinstance(pop_size, (int, np.integer)) or isinstance(pop_size, bool) or pop_size < 2:
        raise ValueError(f"es.pop_size must be an integer >= 2, got {pop_size!r}")
    if kind == "openes" and pop_size % 2:
        raise ValueError(f"es.pop_size must be even for openes (antithetic pairs), got {pop_size}")
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"es.optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    return Strategy(kind, int(pop_size), optimizer)


_DEFAULTS = {"kohl_stone": (0.1, 0.1), "openes": (0.1, 0.03)}   # (sigma, learning_rate), z units


def default_hyper(kind: str) -> ESHyper:
    if kind not in _DEFAULTS:
        raise ValueError(f"es.kind must be one of {KINDS}, got {kind!r}")
    sigma, lr = _DEFAULTS[kind]
    return ESHyper(jnp.float32(sigma), jnp.float32(lr))


def _tx(strategy: Strategy, learning_rate) -> optax.GradientTransformation:
    factory = optax.sgd if strategy.optimizer == "sgd" else optax.adam
    return optax.inject_hyperparams(factory)(learning_rate=learning_rate)


def _vector(name: str, v, n: int, fill: float) -> jnp.ndarray:
    v = jnp.full((n,), fill, jnp.float32) if v is None else jnp.asarray(v, jnp.float32)
    v = jnp.broadcast_to(v, (n,)) if v.ndim == 0 else v
    if v.shape != (n,):
        raise ValueError(f"es.init: {name} must have shape ({n},), got {v.shape}")
    return v


def _concrete(x):
    """numpy value of x, or None under a trace (then value checks are the caller's job)."""
    try:
        return np.asarray(x)
    except jax.errors.TracerArrayConversionError:
        return None


def init(strategy: Strategy, x0, hyper: ESHyper, scale=None, lower=None, upper=None) -> ESState:
    """Start at x0 (n,) in parameter units, clipped into [lower, upper]."""
    x0 = jnp.asarray(x0, jnp.float32)
    if x0.ndim != 1:
        raise ValueError(f"es.init: x0 must be a flat (n,) vector, got shape {x0.shape}")
    n = x0.shape[0]
    scale = _vector("scale", scale, n, 1.0)
    lower = _vector("lower", lower, n, -jnp.inf)
    upper = _vector("upper", upper, n, jnp.inf)
    checks = [_concrete(v) for v in (x0, scale, lower, upper)]
    if all(c is not None for c in checks):
        cx, cs, cl, cu = checks
        if not np.all(np.isfinite(cx)):
            raise ValueError("es.init: x0 must be finite")
        if not np.all(np.isfinite(cs) & (cs > 0)):
            raise ValueError("es.init: scale must be positive and finite")
        if not np.all(cl <= cu):
            raise ValueError("es.init: lower must be <= upper")
    mean = jnp.clip(x0, lower, upper)
    opt_state = _tx(strategy, jnp.asarray(hyper.learning_rate, jnp.float32)).init(mean / scale)
    return ESState(mean, opt_state, jnp.zeros((), jnp.int32), scale, lower, upper)


def ask(strategy: Strategy, state: ESState, key, hyper: ESHyper) -> jnp.ndarray:
    """(pop_size, n) candidates in parameter units, clipped to [lower, upper]."""
    n, p = state.mean.shape[0], strategy.pop_size
    if strategy.kind == "kohl_stone":
        noise = jax.random.randint(key, (p, n), -1, 2).astype(jnp.float32)
    else:
        half = jax.random.normal(key, (p // 2, n), jnp.float32)
        noise = jnp.concatenate([half, -half])
    # Perturb in parameter units so that a zero perturbation gives back the mean bit for bit:
    # tell relies on it to sort Kohl-Stone candidates into their groups.
    cand = state.mean + noise * (hyper.sigma * state.scale)
    return jnp.clip(cand, state.lower, state.upper)


def _clean_fitness(fitness: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Non-finite -> just below the finite minimum; returns (fitness, any finite).

    Just below, not far below: Kohl-Stone averages raw fitness, and a far outlier would drown
    the group differences of every parameter (1% of the spread keeps ranks and averages sane).
    """
    f = jnp.asarray(fitness, jnp.float32)
    finite = jnp.isfinite(f)
    any_finite = jnp.any(finite)
    lo = jnp.min(jnp.where(finite, f, jnp.inf))
    hi = jnp.max(jnp.where(finite, f, -jnp.inf))
    spread = hi - lo
    gap = 0.01 * jnp.where(spread > 0, spread, jnp.maximum(jnp.abs(lo), 1.0))
    f = jnp.where(finite, f, lo - gap)
    return jnp.where(any_finite, f, 0.0), any_finite


def _kohl_stone_direction(state: ESState, cand, f, hyper: ESHyper, visited=None) -> jnp.ndarray:
    eps = hyper.sigma * state.scale
    d = cand - state.mean
    # A zero perturbation reproduces the mean exactly (see ask), so any clear difference is a
    # ±1 perturbation, even one the bounds shortened. One that a bound cancelled completely
    # (mean on the bound) was evaluated at the mean, and counts as 0.
    tol = 1e-2 * eps
    groups = jnp.stack([d < -tol, jnp.abs(d) <= tol, d > tol]).astype(jnp.float32)  # (3, p, n)
    if visited is not None:
        groups = groups * visited[None]
    count = groups.sum(1)
    avg = jnp.einsum("gpn,p->gn", groups, f) / jnp.maximum(count, 1.0)
    (a_m, a_0, a_p), (h_m, h_0, h_p) = avg, count > 0
    central = jnp.where(h_0 & (a_0 > a_p) & (a_0 > a_m), 0.0, a_p - a_m)
    # A parameter on a bound has an empty group on the bound's side; the one-sided difference
    # (x2: it spans one ε, not two) still says whether moving inward helps. Without it a
    # parameter that starts on its bound (deadband = 0) could never leave it.
    up_only = jnp.where(h_0, jnp.maximum(2.0 * (a_p - a_0), 0.0), 0.0)
    down_only = jnp.where(h_0, jnp.minimum(2.0 * (a_0 - a_m), 0.0), 0.0)
    a = jnp.where(h_p & h_m, central, jnp.where(h_p, up_only, jnp.where(h_m, down_only, 0.0)))
    norm = jnp.linalg.norm(a)
    return jnp.where(norm > 0, a / jnp.where(norm > 0, norm, 1.0), 0.0)


def _centred_ranks(f: jnp.ndarray) -> jnp.ndarray:
    """Ranks in [-0.5, 0.5]; ties share their mean rank, so equal fitness carries no weight."""
    s = jnp.sort(f)
    rank = 0.5 * (jnp.searchsorted(s, f, side="left") + jnp.searchsorted(s, f, side="right") - 1)
    return rank.astype(jnp.float32) / (f.shape[0] - 1) - 0.5


def _openes_gradient(state: ESState, cand, f, hyper: ESHyper, visited=None) -> jnp.ndarray:
    step = hyper.sigma * state.scale
    safe = jnp.where(step > 0, step, 1.0)
    eps = jnp.where(step > 0, (cand - state.mean) / safe, 0.0)   # clipped ones: biased, bounded
    if visited is not None:
        eps = eps * visited
    w = _centred_ranks(f)
    sigma = jnp.where(hyper.sigma > 0, hyper.sigma, jnp.inf)       # σ = 0: no information
    return (w @ eps) / (f.shape[0] * sigma)


def tell(strategy: Strategy, state: ESState, candidates, fitness, hyper: ESHyper,
         visited=None) -> ESState:
    """One update from `ask`'s candidates (pop_size, n) and their fitness (pop_size,).
    `visited` (pop_size, n), optional: 1 where the candidate's trials read the entry, 0
    where they cannot have depended on it (see the module's doc)."""
    cand = jnp.asarray(candidates, jnp.float32)
    f, any_finite = _clean_fitness(fitness)
    if visited is not None:
        visited = jnp.asarray(visited, jnp.float32)
        if visited.shape != cand.shape:
            raise ValueError(f"es.tell: visited must have the candidates' shape {cand.shape}, "
                             f"got {visited.shape}")
    if strategy.kind == "kohl_stone":
        ascent = _kohl_stone_direction(state, cand, f, hyper, visited)
    else:
        ascent = _openes_gradient(state, cand, f, hyper, visited)
    lr = jnp.asarray(hyper.learning_rate, jnp.float32)
    opt_state = state.opt_state._replace(
        hyperparams={**state.opt_state.hyperparams, "learning_rate": lr})
    z = state.mean / state.scale
    updates, new_opt = _tx(strategy, lr).update(-ascent, opt_state, z)
    if visited is not None:
        # Lazily: an entry no candidate read neither moves nor updates its optimiser
        # moments (Adam would otherwise coast on its momentum from earlier episodes).
        read = jnp.any(visited > 0, axis=0)
        updates = jnp.where(read, updates, 0.0)
        new_opt = jax.tree.map(
            lambda new, old: jnp.where(read, new, old) if jnp.shape(new) == read.shape else new,
            new_opt, opt_state)
    mean = jnp.clip(optax.apply_updates(z, updates) * state.scale, state.lower, state.upper)
    # Skip, rather than take a zero step: Adam's moments would still move the mean, and a NaN
    # in them would poison every later step.
    ok = (any_finite & jnp.any(ascent != 0) & jnp.all(jnp.isfinite(ascent))
          & jnp.all(jnp.isfinite(mean)))
    keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
    return state._replace(mean=keep(mean, state.mean),
                          opt_state=jax.tree.map(keep, new_opt, opt_state),
                          generation=state.generation + 1)
