"""Evolution strategies (es.py): toy problems, bounds, NaN safety, traced hyperparameters,
Kohl-Stone's group rule by hand, bad input."""

# isort: off
import pushrec_jax  # noqa: F401  (first: it sets an XLA flag before JAX starts)
# isort: on

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pushrec_jax.config import TABLE_PRESETS
from pushrec_jax.control import policy
from pushrec_jax.learn import es

P0 = policy.zeros(TABLE_PRESETS["small"])
X0, UNRAVEL = ravel_pytree(P0)
N = X0.shape[0]
F32 = jnp.float32


def _hyper(sigma, lr):
    return es.ESHyper(F32(sigma), F32(lr))


def _run(strategy, state, hyper, fitness_fn, generations, seed=0):
    """`generations` ask/tell steps in one jitted scan; returns (state, means (G, n))."""
    def body(st, key):
        cand = es.ask(strategy, st, key, hyper)
        st = es.tell(strategy, st, cand, fitness_fn(cand), hyper)
        return st, st.mean

    keys = jax.random.split(jax.random.PRNGKey(seed), generations)
    return jax.jit(lambda st: jax.lax.scan(body, st, keys))(state)


def _quadratic(target):
    return jax.vmap(lambda x: -jnp.sum((x - target) ** 2))


@pytest.mark.parametrize("kind,pop,optimizer,gens", [
    ("kohl_stone", 20, "sgd", 300),   # the paper's 20 trials per episode
    ("openes", 64, "sgd", 200),
    ("openes", 64, "adam", 200),
])
def test_solves_quadratic_over_table_pytree(kind, pop, optimizer, gens):
    assert N == 72 and P0.gain.shape == (1, 1, 1, 1, 1, 1, 3, 2, 3)
    target = 0.5 * jax.random.normal(jax.random.PRNGKey(1), (N,))
    strat = es.make(kind, pop, optimizer)
    hyper = es.default_hyper(kind)
    state, means = _run(strat, es.init(strat, X0, hyper), hyper, _quadratic(target), gens)
    d0 = float(jnp.linalg.norm(X0 - target))
    d = float(jnp.linalg.norm(state.mean - target))
    assert d < 0.1 * d0, (d, d0)
    assert int(state.generation) == gens
    assert isinstance(UNRAVEL(state.mean), policy.TableParams)


def _table_vector(deadband, gain, punch, saturation):
    return ravel_pytree(policy.TableParams(*(jnp.full_like(P0.gain, v)
                                             for v in (deadband, gain, punch, saturation))))[0]


@pytest.mark.parametrize("kind,pop", [("kohl_stone", 20), ("openes", 20)])
def test_improves_toy_trial_with_units_and_bounds(kind, pop):
    """A trial-shaped fitness: -(mean R) - penalty * fell, fell a threshold on the table.

    Parameters have different units (scale) and deadband / saturation are >= 0 and start on
    that bound, as the zero table does.
    """
    scale = _table_vector(0.1, 1.0, 0.03, 0.03)
    lower = _table_vector(0.0, -jnp.inf, -jnp.inf, 0.0)
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    a = jax.random.normal(k1, (4, N)) * scale / jnp.sqrt(N)   # 4 pushes' responses
    push = jnp.array([1.0, -0.5, 0.7, 0.3])

    def trial(x):
        mean_r = jnp.mean((push - a @ x) ** 2)
        fell = (a[0] @ x) < 0.5 * push[0]       # too weak a response to the hardest push
        return -mean_r - 10.0 * fell, mean_r, fell

    strat = es.make(kind, pop)
    hyper = es.default_hyper(kind)
    state0 = es.init(strat, X0, hyper, scale=scale, lower=lower)
    state, means = _run(strat, state0, hyper, jax.vmap(lambda x: trial(x)[0]), 100)
    f0, r0, fell0 = trial(X0)
    f, r, fell = trial(state.mean)
    assert bool(fell0) and not bool(fell)
    assert float(r) < 0.2 * float(r0), (float(r), float(r0))
    assert bool(jnp.all(means >= lower))
    # Some bounded parameters left their bound: the one-sided rule lets them.
    assert bool(jnp.any((state.mean > 0) & (lower == 0)))


@pytest.mark.parametrize("kind,pop", [("kohl_stone", 20), ("openes", 32)])
def test_bounds_hold_and_are_reached(kind, pop):
    bounded = jnp.arange(N) < 10
    lower = jnp.where(bounded, 0.0, -jnp.inf)
    # Below the bound on 0..4 (the mean must end on it), above it on 5..9 (it must leave it).
    target = jnp.where(jnp.arange(N) < 5, -1.0, 0.8)
    strat = es.make(kind, pop)
    hyper = es.default_hyper(kind)
    state0 = es.init(strat, X0, hyper, lower=lower)
    cand = es.ask(strat, state0, jax.random.PRNGKey(0), hyper)
    assert bool(jnp.all(cand >= lower))
    state, means = _run(strat, state0, hyper, _quadratic(target), 300)
    assert bool(jnp.all(means >= lower))
    np.testing.assert_allclose(state.mean[:5], 0.0, atol=0.05)
    np.testing.assert_allclose(state.mean[5:10], 0.8, atol=0.2)


@pytest.mark.parametrize("kind,optimizer", [("kohl_stone", "sgd"), ("openes", "adam")])
def test_nan_fitness_never_reaches_the_mean(kind, optimizer):
    target = jnp.linspace(-1.0, 1.0, N)
    strat = es.make(kind, 20, optimizer)
    hyper = es.default_hyper(kind)
    quad = _quadratic(target)

    def fitness(cand):   # every third trial "blows up": NaN, +inf, -inf
        f = quad(cand)
        bad = jnp.array([jnp.nan, jnp.inf, -jnp.inf])[jnp.arange(20) % 3]
        return jnp.where(jnp.arange(20) % 3 == 0, bad[jnp.arange(20) // 3 % 3], f)

    state, means = _run(strat, es.init(strat, X0, hyper), hyper, fitness, 200)
    assert bool(jnp.all(jnp.isfinite(means)))
    assert float(jnp.linalg.norm(state.mean - target)) < 0.3 * float(jnp.linalg.norm(target))

    # All non-finite: no step, optimiser state untouched, the generation still counts.
    cand = es.ask(strat, state, jax.random.PRNGKey(9), hyper)
    after = es.tell(strat, state, cand, jnp.full((20,), jnp.nan), hyper)
    np.testing.assert_array_equal(after.mean, state.mean)
    jax.tree.map(np.testing.assert_array_equal, after.opt_state, state.opt_state)
    assert int(after.generation) == int(state.generation) + 1


def test_infinite_fitness_counts_as_worst():
    strat = es.make("kohl_stone", 3)
    hyper = _hyper(0.1, 0.05)
    state = es.init(strat, jnp.zeros(1), hyper)
    cand = jnp.array([[-0.1], [0.0], [0.1]])
    after = es.tell(strat, state, cand, jnp.array([1.0, 0.5, jnp.inf]), hyper)
    np.testing.assert_allclose(after.mean, [-0.05], rtol=1e-6)   # + is worst: step down


def test_hyperparameters_are_traced_no_recompile_and_vmap():
    strat = es.make("openes", 8, "adam")
    state = es.init(strat, X0, _hyper(0.1, 0.03))
    ask = jax.jit(lambda st, k, h: es.ask(strat, st, k, h))
    tell = jax.jit(lambda st, c, f, h: es.tell(strat, st, c, f, h))
    quad = _quadratic(jnp.ones(N))
    for i, (sigma, lr) in enumerate([(0.1, 0.03), (0.5, 0.2), (0.02, 1e-3)]):
        h = _hyper(sigma, lr)
        cand = ask(state, jax.random.PRNGKey(i), h)
        state = tell(state, cand, quad(cand), h)
        assert float(state.opt_state.hyperparams["learning_rate"]) == pytest.approx(lr)
    assert ask._cache_size() == 1 and tell._cache_size() == 1

    # Strategy is hashable: a static argument works directly.
    tell_static = jax.jit(es.tell, static_argnums=0)
    tell_static(strat, state, cand, quad(cand), _hyper(0.1, 0.03))
    assert hash(strat) == hash(es.make("openes", 8, "adam"))

    ks = es.make("kohl_stone", 20)
    quad2 = _quadratic(0.5 * jnp.ones(N))

    def sweep(sigma):
        h = es.ESHyper(sigma, F32(0.1))
        return _run(ks, es.init(ks, X0, h), h, quad2, 30)[0].mean

    means = jax.jit(jax.vmap(sweep))(jnp.array([0.02, 0.1, 0.5], F32))
    assert means.shape == (3, N) and bool(jnp.all(jnp.isfinite(means)))
    assert not np.allclose(means[0], means[1]) and not np.allclose(means[1], means[2])


@pytest.mark.parametrize("fitness,step", [
    ([0.0, 1.0, 0.5], 0.0),     # Avg0 best: A = 0, no step (though Avg+ > Avg-)
    ([0.0, 1.0, 2.0], +1.0),    # Avg+ best: step up by the learning rate
    ([2.0, 1.0, 0.0], -1.0),
    ([0.0, 1.0, 3.0], +1.0),    # Avg0 beats only Avg-: still a step
])
def test_kohl_stone_groups_1d(fitness, step):
    strat = es.make("kohl_stone", 3)
    hyper = _hyper(0.1, 0.05)
    state = es.init(strat, jnp.array([0.3]), hyper, scale=jnp.array([2.0]))
    cand = jnp.array([[0.3 - 0.2], [0.3], [0.3 + 0.2]])   # ε = σ · scale = 0.2
    after = es.tell(strat, state, cand, jnp.array(fitness), hyper)
    np.testing.assert_allclose(after.mean, [0.3 + step * 0.05 * 2.0], rtol=1e-6)


def test_kohl_stone_direction_is_normalised_per_unit():
    """All 9 sign pairs, fitness 3 s1 + s2: A = (6, 2), step lr · scale · A / |A|."""
    strat = es.make("kohl_stone", 9)
    hyper = _hyper(0.1, 0.05)
    scale = jnp.array([2.0, 0.5])
    state = es.init(strat, jnp.zeros(2), hyper, scale=scale)
    s = jnp.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], F32)
    after = es.tell(strat, state, s * 0.1 * scale, 3 * s[:, 0] + s[:, 1], hyper)
    np.testing.assert_allclose(after.mean, 0.05 * scale * jnp.array([3.0, 1.0]) / np.sqrt(10),
                               rtol=1e-5)


def test_kohl_stone_empty_groups():
    strat = es.make("kohl_stone", 2)
    hyper = _hyper(0.1, 0.05)
    state = es.init(strat, jnp.zeros(1), hyper)
    # Only + and 0 seen: the one-sided difference still points up.
    up = es.tell(strat, state, jnp.array([[0.1], [0.0]]), jnp.array([1.0, 0.0]), hyper)
    np.testing.assert_allclose(up.mean, [0.05], rtol=1e-6)
    # Only + seen: nothing to compare, no step.
    same = es.tell(strat, state, jnp.array([[0.1], [0.1]]), jnp.array([1.0, 0.0]), hyper)
    np.testing.assert_array_equal(same.mean, [0.0])


def test_openes_antithetic_pair_by_hand():
    strat = es.make("openes", 2)
    hyper = _hyper(0.1, 0.03)
    state = es.init(strat, jnp.array([1.0]), hyper)
    cand = es.ask(strat, state, jax.random.PRNGKey(0), hyper)
    np.testing.assert_allclose(cand[0] - 1.0, -(cand[1] - 1.0), rtol=1e-6)
    # ranks (+0.5, -0.5), ε = (+1, -1): g = 1 / (2σ) = 5, sgd step 0.03 · 5.
    after = es.tell(strat, state, jnp.array([[1.1], [0.9]]), jnp.array([1.0, 0.0]), hyper)
    np.testing.assert_allclose(after.mean, [1.0 + 0.15], rtol=1e-6)
    # Equal fitness: zero weights, no step (even with ties in the sort).
    tied = es.tell(strat, state, jnp.array([[1.1], [0.9]]), jnp.array([2.0, 2.0]), hyper)
    np.testing.assert_array_equal(tied.mean, [1.0])


@pytest.mark.parametrize("args,field", [
    (("nope", 20), "kind"),
    (("openes", 21), "pop_size"),
    (("kohl_stone", 1), "pop_size"),
    (("kohl_stone", 20, "rmsprop"), "optimizer"),
])
def test_make_rejects_bad_input(args, field):
    with pytest.raises(ValueError, match=field) as err:
        es.make(*args)
    assert "\n" not in str(err.value)


def test_init_rejects_bad_vectors():
    strat, hyper = es.make("kohl_stone", 20), es.default_hyper("kohl_stone")
    with pytest.raises(ValueError, match="scale"):
        es.init(strat, X0, hyper, scale=jnp.zeros(N))
    with pytest.raises(ValueError, match="lower"):
        es.init(strat, X0, hyper, lower=jnp.zeros(3))
    with pytest.raises(ValueError, match="kind"):
        es.default_hyper("nope")


@pytest.mark.parametrize("kind,pop,optimizer", [("kohl_stone", 20, "sgd"),
                                                ("openes", 64, "adam")])
def test_entries_no_candidate_read_stay_put(kind, pop, optimizer):
    """A table whose trials read only some cells: the fitness depends on half the entries.
    With `visited`, the other half keeps its start exactly, and the read half still solves
    its quadratic; without it, noise moves the unread half as far as the read one (the drift
    `es.visited_only` removes)."""
    read = jnp.arange(N) < N // 2
    target = jnp.where(read, 0.5 * jax.random.normal(jax.random.PRNGKey(1), (N,)), 0.0)
    fitness = jax.vmap(lambda x: -jnp.sum(jnp.where(read, x - target, 0.0) ** 2))
    strat = es.make(kind, pop, optimizer)
    hyper = es.default_hyper(kind)
    visited = jnp.broadcast_to(read, (pop, N))

    def run(mask):
        def body(st, key):
            cand = es.ask(strat, st, key, hyper)
            return es.tell(strat, st, cand, fitness(cand), hyper, mask), None

        keys = jax.random.split(jax.random.PRNGKey(0), 200)
        return jax.jit(lambda st: jax.lax.scan(body, st, keys)[0])(es.init(strat, X0, hyper))

    masked, plain = run(visited), run(None)
    x = np.asarray(masked.mean)
    np.testing.assert_array_equal(x[~np.asarray(read)], np.asarray(X0)[~np.asarray(read)])
    d0 = float(jnp.linalg.norm(jnp.where(read, X0 - target, 0.0)))
    assert float(jnp.linalg.norm(jnp.where(read, masked.mean - target, 0.0))) < 0.1 * d0
    drift = np.abs(np.asarray(plain.mean - X0))[~np.asarray(read)]
    assert drift.mean() > 0.05, drift.mean()


def test_visited_of_the_wrong_shape_is_refused():
    strat = es.make("openes", 4)
    hyper = es.default_hyper("openes")
    state = es.init(strat, X0, hyper)
    cand = es.ask(strat, state, jax.random.PRNGKey(0), hyper)
    with pytest.raises(ValueError, match="visited must have the candidates' shape"):
        es.tell(strat, state, cand, jnp.zeros(4), hyper, jnp.ones((4, N - 1)))


def test_an_entry_read_no_longer_stops_at_once_under_adam():
    """The lazy update: once no candidate reads an entry, Adam's momentum does not carry it
    on (an eager Adam step would keep moving it for many generations)."""
    strat = es.make("openes", 64, "adam")
    hyper = es.default_hyper("openes")
    target = 0.5 * jax.random.normal(jax.random.PRNGKey(1), (N,))
    fitness = _quadratic(target)
    read_all = jnp.ones((64, N))
    read_none_of_0 = read_all.at[:, 0].set(0.0)
    state = es.init(strat, X0, hyper)
    for g in range(10):
        cand = es.ask(strat, state, jax.random.PRNGKey(g), hyper)
        state = es.tell(strat, state, cand, fitness(cand), hyper, read_all)
    assert float(state.mean[0]) != float(X0[0])          # it was read, and moved
    x0 = float(state.mean[0])
    for g in range(10, 20):
        cand = es.ask(strat, state, jax.random.PRNGKey(g), hyper)
        state = es.tell(strat, state, cand, fitness(cand), hyper, read_none_of_0)
    assert float(state.mean[0]) == x0                    # not read since: not moved
    assert np.any(np.asarray(state.mean[1:]) != 0)
