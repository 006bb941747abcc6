"""Several processes, one run: JAX's distributed runtime for the episode loop.

Each process owns its local devices; `jax.distributed.initialize` joins them into one set of
global devices, and the trainer's mesh spans them all (`trial.trial_mesh`). An episode's
trials are split over every device of every process in one SPMD program; the fitness comes
back replicated to every device; each process then computes the same ES update on its own
first device (the same program on the same numbers: the same table everywhere). Only
process 0 writes the run folder (metrics, checkpoints, export, figures) and reads its
checkpoint on a resume, sending the state to the others (`Group.broadcast`); the others
read at most the run's robot name (`train_es.py --resume` without `--robot`).

Errors are agreed on, not left to hang: a process that fails a check before the episodes
(a bad config, a missing file, a run folder that refuses) posts its one line to the
coordinator's key-value store, every process reads every process's verdict, and all of
them stop with the same line (`Group.agree`). A process that dies later stops sending
heartbeats, and the runtime ends the others after `timeout_s` (JAX's own fatal error).

On CPUs the collectives go through gloo (`jax_cpu_collectives_implementation`), so the
multi-process path runs on one laptop: `experiments/launch_local.py N -- ARGS`.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from typing import Callable

# JAX is imported inside the functions: importing this module starts nothing.

DEFAULT_TIMEOUT_S = 120     # joining, agreeing, and a dead peer's heartbeat


class DistributedError(RuntimeError):
    """Another process of the run failed a check (its line), or did not answer in time."""


@dataclasses.dataclass(frozen=True)
class Group:
    """This process's place in the run: `index` of `count` processes, and the timeout of
    every wait on the others."""

    index: int
    count: int
    timeout_s: int = DEFAULT_TIMEOUT_S

    @property
    def writer(self) -> bool:
        """Process 0 reads and writes the run folder; the others write nothing."""
        return self.index == 0

    def agree(self, stage: str, error: str | None) -> None:
        """Every process posts `error` (None: this process is fine) for `stage`; raises
        DistributedError with the first failing process's line on every process, or when a
        process has not posted within the timeout. One process: raises its own error."""
        if self.count == 1:
            if error is not None:
                raise DistributedError(error)
            return
        client = _client()
        key = f"pushrec/agree/{_next()}/{stage}"    # every process calls in the same order
        client.key_value_set(f"{key}/{self.index}", error or "")
        for i in range(self.count):
            try:
                got = client.blocking_key_value_get(f"{key}/{i}", self.timeout_s * 1000)
            except Exception as err:   # the runtime's deadline error: no answer from i
                raise DistributedError(f"process {i} did not reach '{stage}' within "
                                       f"{self.timeout_s} s ({type(err).__name__})") from None
            if got:
                raise DistributedError(got if i == self.index else f"process {i}: {got}")

    def broadcast_text(self, text: str) -> str:
        """Process 0's `text` on every process (through the coordinator's key-value
        store; no device computation)."""
        if self.count == 1:
            return text
        key = f"pushrec/text/{_next()}"
        client = _client()
        if self.writer:
            client.key_value_set(key, text)
        try:
            return client.blocking_key_value_get(key, self.timeout_s * 1000)
        except Exception as err:
            raise DistributedError(f"process 0 did not answer within {self.timeout_s} s "
                                   f"({type(err).__name__})") from None

    def done_together(self) -> None:
        """The end of the run: process 0 says it has written everything; the others wait
        for that before they exit (a process that leaves JAX's runtime early makes the
        runtime end the others after the shutdown timeout, process 0 mid-write included).
        Process 0 dying instead ends them through the runtime's heartbeat."""
        if self.count == 1:
            return
        client = _client()
        if self.writer:
            client.key_value_set("pushrec/done", "1")
        else:
            client.blocking_key_value_get("pushrec/done", _DONE_WAIT_MS)

    def broadcast(self, tree):
        """Process 0's `tree` (arrays or numbers) on every process, as NumPy arrays."""
        if self.count == 1:
            return tree
        from jax.experimental import multihost_utils  # boundary: imports nothing at load

        return multihost_utils.broadcast_one_to_all(tree)


SINGLE = Group(0, 1)
_TIMEOUT_S = [DEFAULT_TIMEOUT_S]    # the run's, set by `initialize`
_CALLS = [0]        # agree / broadcast_text calls so far: each its own key, in step
_DONE_WAIT_MS = 7 * 24 * 3600 * 1000   # process 0's finish (MuJoCo C included): no limit


def _next() -> int:
    _CALLS[0] += 1
    return _CALLS[0]


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, timeout_s: int = DEFAULT_TIMEOUT_S,
               on_timeout: Callable[[], None] | None = None) -> Group:
    """Join the run: `jax.distributed.initialize` with gloo collectives for CPUs. With no
    arguments the cluster's environment names the coordinator and this process (SLURM,
    Open MPI, ...; or $JAX_COORDINATOR_ADDRESS with the other two given). Before any
    computation. When the others have not all joined after `timeout_s`, `on_timeout()`
    (a line for the user) and exit code 2: JAX's own timeout would abort the process."""
    import jax  # boundary: this module imports nothing at load

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kwargs = {k: v for k, v in (("coordinator_address", coordinator),
                                ("num_processes", num_processes),
                                ("process_id", process_id)) if v is not None}
    joined = threading.Event()

    def watch():
        if not joined.wait(timeout_s):
            if on_timeout is not None:
                on_timeout()
            os._exit(2)
    threading.Thread(target=watch, daemon=True).start()
    try:
        jax.distributed.initialize(**kwargs, initialization_timeout=int(timeout_s) + 30,
                                   heartbeat_timeout_seconds=int(timeout_s),
                                   shutdown_timeout_seconds=int(timeout_s))
    finally:
        joined.set()
    _TIMEOUT_S[0] = int(timeout_s)
    # The runtime's own numbers: jax.process_index() would start the backend, before the
    # caller's $XLA_FLAGS (train.deterministic_gpu) are final.
    from jax._src import distributed  # boundary: the runtime's state, no backend
    state = distributed.global_state
    return Group(int(state.process_id), int(state.num_processes), int(timeout_s))


def barrier(name: str) -> None:
    """Wait until every process reaches `name` (DistributedError after the timeout)."""
    try:
        _client().wait_at_barrier(f"pushrec/{name}", _TIMEOUT_S[0] * 1000)
    except DistributedError:
        raise
    except Exception as err:
        raise DistributedError(f"not every process reached '{name}' within "
                               f"{_TIMEOUT_S[0]} s ({type(err).__name__})") from None


class Lockstep:
    """A jitted program over every process's devices, compiled ahead on each process and
    then entered by all of them together. Its collectives (the trials' gather) time out in
    CPU gloo when one process arrives 30 s after another, which a cold compile on a busy
    host can take; a barrier between the compile and the first run removes that wait.
    Called as the jitted function; one compile per argument signature."""

    def __init__(self, fn, name: str, static_argnums: tuple[int, ...] = ()):
        self.fn, self.name, self.static = fn, name, tuple(static_argnums)
        self.compiled: dict = {}

    def __call__(self, *args):
        import jax  # boundary: this module imports nothing at load

        dyn = [a for i, a in enumerate(args) if i not in self.static]
        sig = repr((tuple(args[i] for i in self.static),
                    jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), dyn)))
        exe = self.compiled.get(sig)
        if exe is None:
            exe = self.fn.lower(*args).compile()
            barrier(f"{self.name}/{len(self.compiled)}")
            self.compiled[sig] = exe
        return exe(*dyn)

    def _cache_size(self) -> int:
        return len(self.compiled)


def _client():
    from jax._src import distributed  # boundary: the runtime's key-value store, no API
    client = distributed.global_state.client
    if client is None:
        raise DistributedError("jax.distributed is not initialized")
    return client
