"""Process-wide JAX settings for the command-line tools: the persistent compilation cache.

MJX programs take tens of seconds to compile on a CPU; with the cache a second run of the
same shapes loads them from disk. The directory is $JAX_COMPILATION_CACHE_DIR or
.cache/jax at the project root (the Makefile sets the same).
"""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parent.parent / ".cache" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    import jax

    where = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or DEFAULT_DIR)
    jax.config.update("jax_compilation_cache_dir", str(where))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return where
