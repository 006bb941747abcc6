"""Process-wide JAX settings: the persistent compilation cache and a CPU thread-pool guard.

MJX programs take tens of seconds to compile on a CPU; with the cache a second run of the
same shapes loads them from disk. The directory is $JAX_COMPILATION_CACHE_DIR or
.cache/jax at the project root (the Makefile sets the same).

XLA's CPU backend runs large vmapped programs on a multithreaded Eigen pool that can wedge
(the process sits at 0 % CPU forever; seen here once in a CI run of the Brax-wrapped env
test, and reported upstream for vmapped graphs). `--xla_cpu_multi_thread_eigen=false`
avoids it for a few per cent of CPU speed; `guard_cpu_thread_pool` adds it to XLA_FLAGS
unless the user set that flag themselves. It is read when the backend starts, so the
package applies it on import. It does nothing on a GPU.
"""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parent.parent / ".cache" / "jax"
EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"


def guard_cpu_thread_pool() -> None:
    """Add `EIGEN_FLAG` to $XLA_FLAGS unless the flag is already there (either value)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {EIGEN_FLAG}".strip()


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    import jax

    where = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or DEFAULT_DIR)
    jax.config.update("jax_compilation_cache_dir", str(where))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return where
