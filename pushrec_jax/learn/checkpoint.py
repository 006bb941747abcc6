"""Atomic save / resume of the whole training state.

A checkpoint is one `.npz` (no pickle): the leaves of the training-state pytree as
`leaf_0000 ...`, the number of leaves, the episode reached, the run's config as JSON and its seed, so
that a resume with another config or seed is refused instead of silently mixed. Loading needs a
template state of the same structure (a fresh `init`): the leaves go back into its treedef.

Writes go to a temporary file in the same folder, are flushed to disk, then renamed over
the old checkpoint (`os.replace` is atomic on POSIX): a crash mid-write leaves the previous
checkpoint intact.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax.deploy import export


class CheckpointError(ValueError):
    """A checkpoint that cannot resume this run; the message says why in one line."""


def save(path: str | os.PathLike, state, episode: int, config_json: str,
         seed: int | None = None) -> Path:
    """Write `state` after `episode` episodes of the run of `config_json` and `seed`."""
    leaves = jax.tree.leaves(state)
    arrays = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update(n_leaves=np.asarray(len(leaves)), episode=np.asarray(episode),
                  config_json=np.asarray(config_json))
    if seed is not None:
        arrays["seed"] = np.asarray(int(seed), np.int64)
    for k, a in arrays.items():
        if a.dtype.kind == "f" and np.any(np.isnan(a)):   # +-inf bounds are legitimate
            raise CheckpointError(f"checkpoint: refusing to save NaN in {k}")
    return export.write_npz_atomic(path, arrays)


def same_run(config_a: str, config_b: str) -> bool:
    """Whether two configs (JSON) describe one run: equal but for `train.episodes` and
    `train.time_budget_s`, which only say where the loop stops (episode keys, the optimiser
    and its hyper-parameters do not depend on them), so a finished run resumed with more
    episodes (or seconds) goes on. Both are read
    as this code reads a config, so a field or section a checkpoint's config lacks counts
    at its default."""

    def key(text):
        d = json.loads(text)
        try:
            d = config_lib.to_dict(config_lib.from_dict(config_lib.Config, d))
        except (config_lib.ConfigError, TypeError, AttributeError):
            pass              # not a config this code can read: compared as written
        d.get("train", {}).pop("episodes", None)
        d.get("train", {}).pop("time_budget_s", None)
        return d
    return key(config_a) == key(config_b)


def check_config(path: str | os.PathLike, config_json: str, seed: int | None = None) -> int:
    """The episode a checkpoint reached; refuse (CheckpointError) one written under another
    config (`same_run`) or, given `seed`, another seed (a checkpoint without one passes):
    cheap, so a resume can say so before anything compiles."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            written, episode = str(z["config_json"]), int(z["episode"])
            theirs = int(z["seed"]) if "seed" in z.files else None
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no checkpoint to resume from") from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError):
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated?)") from None
    if not same_run(written, config_json):
        raise CheckpointError(f"{path}: written by a run with another config; resume with the "
                              f"same --preset and --set, or use a new --out")
    if seed is not None and theirs is not None and theirs != int(seed):
        raise CheckpointError(f"{path}: written by a run with --seed {theirs}; resume with "
                              f"--seed {theirs}, or use a new --out")
    return episode


def load(path: str | os.PathLike, template, config_json: str):
    """(state, episode) from `path`, its leaves put into `template`'s structure."""

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no checkpoint to resume from") from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated?)") from None
    for k in ("n_leaves", "episode", "config_json"):
        if k not in raw:
            raise CheckpointError(f"{path}: missing field '{k}'")
    if not same_run(str(raw["config_json"]), config_json):
        raise CheckpointError(f"{path}: written by a run with another config; resume with the "
                              f"same --preset and --set, or use a new --out")
    leaves, treedef = jax.tree.flatten(template)
    if int(raw["n_leaves"]) != len(leaves):
        raise CheckpointError(f"{path}: holds {int(raw['n_leaves'])} arrays, this state has "
                              f"{len(leaves)}")
    new = []
    for i, ref in enumerate(leaves):
        a = raw[f"leaf_{i:04d}"]
        if a.shape != np.shape(ref) or a.dtype != np.asarray(ref).dtype:
            raise CheckpointError(f"{path}: array {i} is {a.dtype} {a.shape}, expected "
                                  f"{np.asarray(ref).dtype} {np.shape(ref)}")
        new.append(jnp.asarray(a))
    return jax.tree.unflatten(treedef, new), int(raw["episode"])
