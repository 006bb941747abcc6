"""Process-wide JAX settings: the persistent compilation cache and two XLA CPU guards.

MJX programs take tens of seconds to compile on a CPU; with the cache a second run of the
same shapes loads them from disk, and so does every other process of a run (pytest
workers, notebook kernels, scripts), small eager programs included. The directory is
$JAX_COMPILATION_CACHE_DIR or .cache/jax at the project root (the Makefile sets the same).

On a CPU, MJX's Newton solver and mass-matrix solves call Cholesky and triangular solves.
Vmapped, jaxlib hands the whole batch to one LAPACK call, which splits it over XLA's
intra-op thread pool (`ParallelBatchMap`) and waits; on this 2-core machine and in CI that
wait sometimes never ends: the process sits at 0 % CPU for good (seen here in `gdb`:
`lapack_spotrf_ffi` -> `ParallelBatchMap` -> `BlockingCounter::Wait`, every worker idle;
1 hang in 2 fresh-compile runs of the Brax env test). `unbatch_lapack_on_cpu` lowers
batched calls on the CPU to a `lax.map` of one-matrix LAPACK calls instead: no batch to
split, no wait (0 hangs in 5 cold runs of that test), and 17 % slower trials (13.0 vs 15.2 trials/s, batch 32)
where XLA's own HLO Cholesky was 4.7x slower. GPUs are untouched. `robot.mjx()`, the one
door to MJX, applies it.
`guard_cpu_thread_pool` also turns off multithreaded Eigen (upstream reports of vmapped
programs wedging in that pool), unless the user set that flag.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

# No JAX import at module level: `pushrec_jax/__init__` imports this module, and the robot
# runtime must run without JAX.

DEFAULT_DIR = Path(__file__).resolve().parent.parent / ".cache" / "jax"
EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"


def guard_cpu_thread_pool() -> None:
    """Add `EIGEN_FLAG` to $XLA_FLAGS unless the flag is already there (either value)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {EIGEN_FLAG}".strip()


GPU_DETERMINISM_FLAG = "--xla_gpu_deterministic_ops=true"


def deterministic_gpu_ops() -> None:
    """Add `GPU_DETERMINISM_FLAG` to $XLA_FLAGS unless the flag is already there (either
    value): on a GPU, XLA's reductions and scatters then add in a fixed order, so the same
    seed trains the same table on the same card (docs/PERFORMANCE.md: what it costs). CPUs
    are deterministic anyway; the flag changes nothing there. Before JAX's backend starts
    (`train_es.py` with `train.deterministic_gpu`)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_gpu_deterministic_ops" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {GPU_DETERMINISM_FLAG}".strip()


_LINALG_INSTALLED = False


def unbatch_lapack_on_cpu() -> bool:
    """On the CPU, lower batched `cholesky` and `triangular_solve` to a loop of one-matrix
    LAPACK calls (see above); unbatched calls and other platforms are unchanged.

    It reaches into JAX's lowering registry; where that has moved it changes nothing and
    returns False, so a newer JAX still runs (with the upstream behaviour).
    """
    global _LINALG_INSTALLED
    if _LINALG_INSTALLED:
        return True
    try:
        import jax  # boundary: the package import is JAX-free
        from jax._src.interpreters import mlir  # boundary: the package import is JAX-free
        from jax._src.lax import linalg  # boundary: the package import is JAX-free

        chol_lapack = linalg._cholesky_cpu_lowering
        trsm_lapack = linalg._triangular_solve_cpu_lower
    except (ImportError, AttributeError):
        return False

    def looped(prim, n_args, lapack):
        def loop(*args, **params):
            # (..., m, k) operands -> one matrix per iteration of a lax.map
            batch = args[0].shape[:-2]
            flat = [a.reshape((-1,) + a.shape[-2:]) for a in args]
            out = jax.lax.map(lambda xs: prim.bind(*xs, **params), tuple(flat))
            return out.reshape(batch + out.shape[-2:])

        looped_lowering = mlir.lower_fun(loop, multiple_results=False)

        def lowering(ctx, *args, **params):
            if all(len(a.shape) == 2 for a in ctx.avals_in[:n_args]):
                return lapack(ctx, *args, **params)
            return looped_lowering(ctx, *args, **params)
        return lowering

    mlir.register_lowering(linalg.cholesky_p, looped(linalg.cholesky_p, 1, chol_lapack),
                           platform="cpu")
    mlir.register_lowering(linalg.triangular_solve_p,
                           looped(linalg.triangular_solve_p, 2, trsm_lapack), platform="cpu")
    _LINALG_INSTALLED = True
    return True


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    """JAX's persistent compilation cache at `path` (see the module docstring). With
    $PUSHREC_COMPILE_LOG set, this process also logs its compiles there (`log_compiles`)."""
    import jax  # boundary: the package import is JAX-free

    where = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or DEFAULT_DIR)
    jax.config.update("jax_compilation_cache_dir", str(where))
    # Every program, not only the slow ones: a process sets up its env, tables and pushes
    # with hundreds of small eager programs (tens of ms each on a CPU), and every process
    # of a run (pytest workers, notebook kernels, the scripts the tests start) would
    # compile them again. Loading one takes a few ms (docs/PERFORMANCE.md).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if os.environ.get(COMPILE_LOG_ENV):
        log_compiles(os.environ[COMPILE_LOG_ENV], _compile_log_min_s())
    return where


COMPILE_LOG_ENV = "PUSHREC_COMPILE_LOG"
COMPILE_LOG_MIN_ENV = "PUSHREC_COMPILE_LOG_MIN_S"   # the shortest step logged (default 0.5)
_COMPILE_LOGS: set[str] = set()


def _compile_log_min_s() -> float:
    raw = os.environ.get(COMPILE_LOG_MIN_ENV, "0.5")
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not value >= 0:
        raise ValueError(f"${COMPILE_LOG_MIN_ENV} must be a number of seconds >= 0, "
                         f"got {raw!r}")
    return value


def log_compiles(path: str | os.PathLike, min_s: float = 0.5):
    """Append one tab-separated line per JAX compile step of at least `min_s` seconds to
    `path`: unix time, pid, $PYTEST_CURRENT_TEST (or -), the event (a jaxpr trace, the
    lowering, XLA's compile, or the seconds a persistent-cache hit saved), seconds, and the
    function. Every process that enables the cache logs, so a whole `make test` (workers,
    notebook kernels, subprocesses) writes one file: where the suite's time goes, per test
    and per program (docs/PERFORMANCE.md; `experiments/perf/compile_report.py` sums it up).
    Returns a function that stops the logging."""

    import jax  # boundary: the package import is JAX-free

    path = str(path)
    if path in _COMPILE_LOGS:
        return lambda: None
    _COMPILE_LOGS.add(path)

    def listener(event, secs, **kw):
        if secs < min_s or not event.startswith(("/jax/core/compile/",
                                                 "/jax/compilation_cache/compile_time")):
            return
        test = os.environ.get("PYTEST_CURRENT_TEST", "-")
        with open(path, "a") as f:
            f.write(f"{time.time():.1f}\t{os.getpid()}\t{test}\t{event}\t{secs:.2f}\t"
                    f"{kw.get('fun_name', '')}\n")

    jax.monitoring.register_event_duration_secs_listener(listener)

    def stop():
        jax.monitoring.unregister_event_duration_listener(listener)
        _COMPILE_LOGS.discard(path)
    return stop


# The axis name of Brax 0.14.2's training pmaps (`brax.training.agents.ppo.train.
# _PMAP_AXIS_NAME`; tests/test_ppo.py checks it).
BRAX_PMAP_AXIS = "i"


def brax_pmap_compat() -> bool:
    """Give JAX back `device_put_replicated` where it was removed (JAX >= 0.10), for Brax
    0.14.2's training loops (PPO calls it once, to place the training state on the local
    devices). Defined with public APIs as the new `jax.pmap` (shard_map-based) expects its
    inputs: stacked on a leading device axis and sharded along it. Returns True if it
    installed the function, False if JAX still has its own.

    The mesh axis is named as Brax's pmap axis (`BRAX_PMAP_AXIS`): the new pmap returns its
    outputs on `Mesh(devices, (that name,))`, and a state placed on a differently named
    mesh is the same placement but not an equal sharding. Brax carries both kinds from call
    to call, and each new mix compiled its programs again: the training epoch twice and the
    evaluator's unroll four times in one run (measured on the CPU; on a fresh GPU each is a
    full MJX compile). On the pmap's own mesh the epoch compiles once.
    """
    import jax  # boundary: the package import is JAX-free
    import jax.numpy as jnp  # boundary: the package import is JAX-free

    try:
        jax.device_put_replicated  # noqa: B018
        return False
    except AttributeError:
        pass

    def device_put_replicated(x, devices):
        devices = list(devices)
        mesh = jax.sharding.Mesh(np.array(devices), (BRAX_PMAP_AXIS,))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(BRAX_PMAP_AXIS))
        return jax.tree.map(lambda a: jax.device_put(
            jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)

    jax.device_put_replicated = device_put_replicated
    return True


_EVALUATOR_PATCHED = False


def brax_evaluator_compat() -> bool:
    """Give Brax 0.14.2's evaluator (`brax.training.acting.Evaluator.run_evaluation`) the
    same input types at every call, so its MJX unroll compiles once, not twice.

    Its first call (before any training) gets an eval state fresh from a jitted reset, on
    no mesh, and the initial normaliser with a weak-typed `std_eps`; every later call gets
    the state the last unroll returned, typed on the policy parameters' mesh (Brax's pmap
    axis), and a strong `std_eps`. The two kinds are different programs to JAX: 45-70 s
    of MJX compile each on a CPU (measured: the PPO test fixture compiled it twice). Here
    every call's eval state is placed, replicated, on the parameters' mesh and the
    parameters lose their weak types: the same values on the same devices. Returns False,
    changing nothing, where Brax's evaluator has moved.
    """
    global _EVALUATOR_PATCHED
    if _EVALUATOR_PATCHED:
        return True
    try:
        from brax.training import acting  # boundary: Brax is loaded only when PPO runs

        original = acting.Evaluator.run_evaluation
    except (ImportError, AttributeError):
        return False

    import jax  # boundary: the package import is JAX-free
    import jax.numpy as jnp  # boundary: the package import is JAX-free

    def run_evaluation(self, policy_params, *args, **kwargs):
        policy_params = jax.tree.map(lambda x: jnp.asarray(x, x.dtype), policy_params)
        leaves = jax.tree.leaves(policy_params)
        mesh = getattr(leaves[0].sharding, "mesh", None) if leaves else None
        state = getattr(self, "_eval_state_to_donate", None)
        if mesh is not None and state is not None:
            rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
            self._eval_state_to_donate = jax.device_put(state, rep)
        return original(self, policy_params, *args, **kwargs)

    acting.Evaluator.run_evaluation = run_evaluation
    _EVALUATOR_PATCHED = True
    return True
