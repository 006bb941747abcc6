"""The run folder's rules, light enough for a CLI's first second (no JAX): which files make
a run, refusing to write over one, clearing one for a fresh start, atomic writes, and the
stage lines a run prints to stderr.

A folder holds one run. A new run (and `--overwrite`) first removes every file of `RUN_FILES`;
a resumed run first removes its `FINAL` files, which only its finish writes (the export, then
the figure, then summary.json last): a folder is never a mix of two runs, and a summary.json
beside a checkpoint is that checkpoint's. Every file is written to a temporary name in the
folder and renamed over its own (`os.replace`): a kill leaves the old file or the new one.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

from pushrec_jax.config import ConfigError
from pushrec_jax.deploy.export import replace_atomic  # noqa: F401  (folder.replace_atomic)

CONFIG = "config.json"
CHECKPOINT = "checkpoint.npz"              # ES (`train`)
BRAX_PARAMS = "brax_params.pkl"            # PPO (`ppo`)
METRICS = ("metrics.jsonl", "metrics.csv")
PARAMS = "params.npz"
SUMMARY = "summary.json"
FIGURE = "stability_region.png"
SNAPSHOTS = "snapshots"
# What a run's finish writes, in this order (summary.json last: present only once the
# finish is complete).
FINAL = (PARAMS, FIGURE, SUMMARY)
RUN_FILES = (CONFIG, CHECKPOINT, BRAX_PARAMS, *METRICS, SNAPSHOTS, *FINAL)


def run_files(out: str | os.PathLike) -> list[str]:
    """The names of `RUN_FILES` that `out` holds (none when it is missing)."""
    out = Path(out)
    return [n for n in RUN_FILES if (out / n).exists()]


def check_mode(out: str | os.PathLike, resume: bool, overwrite: bool) -> None:
    """Refuse (ConfigError, one line) `--resume` with `--overwrite`, and a new run onto a
    folder that holds one (neither flag). Touches nothing."""
    if resume and overwrite:
        raise ConfigError("--resume goes on from a run, --overwrite removes it: choose one")
    held = run_files(out)
    if held and not (resume or overwrite):
        raise ConfigError(f"--out {out} already holds a run ({', '.join(held)}): --resume "
                          f"goes on from it, --overwrite starts afresh (removing it)")


def check_resumable(out: str | os.PathLike, state_file: str) -> None:
    """Refuse (ConfigError, one line) `--resume` onto a folder without `state_file` (the
    checkpoint a run goes on from)."""
    if not (Path(out) / state_file).is_file():
        what = "holds a run" if run_files(out) else "holds no run"
        fresh = "--overwrite" if run_files(out) else "no --resume"
        raise ConfigError(f"--resume: {out} {what} but no {state_file} to go on from (a run "
                          f"writes it at its first checkpoint); {fresh} starts afresh")


def check_out_dir(out: str | os.PathLike) -> Path:
    """Create `out` (or find it) and prove it writable; ConfigError otherwise."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot write there ({err.strerror or err})") from None
    return out


def clear(out: str | os.PathLike, names=RUN_FILES) -> None:
    """Remove `names` (files or folders) from `out`, and the temporary files of theirs a
    kill left (`.NAME.*`, `.STEM.tmp*`)."""
    out = Path(out)
    for n in names:
        p = out / n
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink(missing_ok=True)
        for tmp in (*out.glob(f".{n}.*"), *out.glob(f".{Path(n).stem}.tmp*")):
            if tmp.is_file():
                tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return replace_atomic(path, lambda tmp: tmp.write_text(text))


class Stages:
    """One line on stderr as each stage of a run starts, with the seconds since the run's
    start (`t0`, perf_counter) and how long the stage before took, with `note()`'s words
    on it (e.g. the programs it compiled or loaded from the cache). Silent when not
    `enabled`; never on stdout (a `--json` line is stdout's only)."""

    def __init__(self, name: str, enabled: bool = True, t0: float | None = None,
                 stream=None, note=None):
        self.name, self.enabled, self.note = name, enabled, note
        self.t0 = time.perf_counter() if t0 is None else t0
        self.stream = stream
        self._last: tuple[str, float] | None = None

    def __call__(self, what: str) -> None:
        now = time.perf_counter()
        note = self.note() if self.note is not None else ""
        if self.enabled:
            took = (f"  ({self._last[0]}: {now - self._last[1]:.1f} s"
                    f"{'; ' + note if note else ''})" if self._last is not None else "")
            print(f"{self.name} [{now - self.t0:6.1f} s] {what}{took}",
                  file=self.stream or sys.stderr, flush=True)
        self._last = (what.split(" (")[0].split(":")[0].strip(), now)
