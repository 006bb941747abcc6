"""Training the table: one jitted `train_step`, a thin episode loop, metrics and checkpoints.

Each episode, as in the paper's algorithm (Sec. IV.B, Kohl & Stone's policy gradient):

    candidates = es.ask(state)                  # C perturbed tables
    pushes     = draw P pushes                  # shared by every candidate (CRN)
    fitness    = mean over pushes of trial fitness(candidate, push)
    state      = es.tell(state, candidates, fitness)

`train_step` also evaluates the current table (the ES mean) on the same pushes, which is
what the progress bar and `fitness_*` report. Per-episode keys come from
`fold_in(PRNGKey(seed), episode)`, so a run resumed from episode k draws exactly what an
uninterrupted one would.

Presets (`PRESETS`, in `presets`) are lists of `--set` overrides on the default `Config`.
The run folder (`folder`): `train` refuses one that holds a run unless told to resume it or
to start afresh (removing it first), and `finish` writes the export, the figure and
summary.json last.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from tqdm.auto import tqdm

from pushrec_jax import config as config_lib
from pushrec_jax.config import Config, ConfigError, Scale
from pushrec_jax.control import policy
from pushrec_jax.deploy import export
from pushrec_jax.eval import evaluate
from pushrec_jax.learn import checkpoint, distributed, es, folder, presets, runs
from pushrec_jax.sim import robot as robot_lib
from pushrec_jax.task import trial
from pushrec_jax.task.env import PushRecoveryEnv

# The presets and the config checks that need no JAX (`presets`), re-exported.
PRESETS, preset_config = presets.PRESETS, presets.preset_config
check_init, init_table_spec = presets.check_init, presets.init_table_spec

# The unit of each table parameter, per input (θ_IMU rad, θ_gyro rad/s, θ_foot rad) and per
# controller output (p_aux m, θ_target rad, x_capture m): one σ fits them all (es.py).
INPUT_UNIT = np.array([0.05, 0.5, 0.05], np.float32)
OUTPUT_UNIT = np.array([0.01, 0.1, 0.03], np.float32)


def start_table(cfg: Config, scale: Scale = Scale()) -> policy.TableParams:
    """The table training starts from (`train.init`): the hand-tuned one (scaled to the
    robot by `scale`, `RobotSpec.scale`), zeros, or an export's table (`check_init`: it
    exists and its bins are `cfg.table`'s)."""
    if cfg.train.init == "default":
        return policy.default_table(cfg.table, scale)
    if cfg.train.init == "zeros":
        return policy.zeros(cfg.table)
    check_init(cfg)
    return export.table_params(export.load(cfg.train.init))


def parameter_bounds(cfg: Config, size: Scale = Scale()) -> tuple[
        policy.TableParams, policy.TableParams, policy.TableParams]:
    """(scale, lower, upper) as tables: deadband, saturation >= 0; punch in [0, limit];
    saturation <= limit; gains free. The limits are `cfg`'s resolved for the robot of
    `size` (`RobotSpec.scale`, `config.resolved`), and the units scaled by `size` as the
    default table's numbers are."""
    shp = policy.shape(cfg.table)
    r = config_lib.resolved(cfg, size).recovery
    limit = np.array([r.p_aux_max_m, r.theta_target_max_rad, r.x_capture_max_m], np.float32)
    out = (OUTPUT_UNIT * np.array([size.foot, 1.0, size.leg], np.float32))[:, None, None]
    inp = (INPUT_UNIT * np.array([1.0, 1.0 / size.time, 1.0], np.float32))[None, None, :]
    lim = limit[:, None, None]
    b = lambda a: np.broadcast_to(np.asarray(a, np.float32), shp)  # noqa: E731
    inf = np.float32(np.inf)
    scale = policy.TableParams(b(inp), b(out / inp), b(out), b(out))
    lower = policy.TableParams(b(0.0), b(-inf), b(0.0), b(0.0))
    upper = policy.TableParams(b(inf), b(inf), b(lim), b(lim))
    return scale, lower, upper


class EpisodeMetrics(NamedTuple):
    fitness: jnp.ndarray        # the current table, mean over the episode's pushes
    fall_rate: jnp.ndarray      # ... and its share of falls
    fitness_mean: jnp.ndarray   # candidates: mean fitness
    fitness_best: jnp.ndarray   # candidates: best fitness
    candidate_fall_rate: jnp.ndarray
    cells_visited: jnp.ndarray  # share of (table cell, channel) pairs any trial read


class Trainer:
    """Holds the env, the strategy and the jitted `train_step` of one configuration."""

    def __init__(self, cfg: Config, robot=None, devices=None):
        self.cfg = cfg.validate()
        robot = robot or robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s,
                                        leg_contacts=cfg.sim.leg_contacts)
        size = robot.spec.scale
        run_cfg = config_lib.resolved(cfg, size)    # the defaults set for this robot
        # Each episode's candidates x pushes are split over these (all, by default; one
        # device runs the same program): trial.evaluate_sharded.
        self.mesh = trial.trial_mesh(devices)
        n_dev = int(self.mesh.devices.size)
        self.shards = cfg.train.shards or n_dev
        if self.shards % n_dev:
            raise ConfigError(f"train.shards={self.shards} is not a multiple of the {n_dev} "
                              f"devices")
        # Shardings fixed in and out of every program: one compilation whatever the inputs'
        # placement (fresh, resumed from NumPy, or the last step's output).
        rep = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec())
        self.replicated = rep
        e = cfg.es
        self.strategy = es.make(e.algorithm, e.candidates, e.optimizer)
        self.hyper = es.ESHyper(jnp.float32(e.sigma), jnp.float32(e.learning_rate))
        start = start_table(cfg, size)
        self.x0, self.unravel = ravel_pytree(start)
        self.scale, self.lower, self.upper = (ravel_pytree(t)[0]
                                              for t in parameter_bounds(run_cfg, size))
        # Entries held at their start (`held_entries`): lower = upper = x0.
        held = jnp.asarray(held_entries(cfg, start))
        held = ravel_pytree(policy.TableParams(*(held,) * 4))[0]
        self.lower = jnp.where(held, self.x0, self.lower)
        self.upper = jnp.where(held, self.x0, self.upper)
        if not np.any(np.asarray(self.lower) < np.asarray(self.upper)):
            raise ConfigError(f"es.learn={list(e.learn)}, es.learn_ws={list(e.learn_ws)} "
                              f"with es.hold_off={e.hold_off} leaves no table entry to learn")
        self.env = PushRecoveryEnv(cfg, robot)     # after the checks: it compiles a tick
        # One episode is three programs. The trials run on the whole mesh; the optimiser's
        # maths (ask, tell) run on one device in programs that do not depend on the mesh,
        # so they compile to the same code, and round alike, on any device count (inside
        # one SPMD program XLA fused them differently on 1 and 4 devices: 4.5e-8 apart).
        # Several processes (the mesh spans devices of others): each computes the same
        # ask and tell on its own first device, and the arrays cross between that device
        # and the mesh through `_to_mesh` / `_to_one` (no transfer between hosts).
        self.multiprocess = not rep.is_fully_addressable
        mine = [d for d in self.mesh.devices.flat if d.process_index == jax.process_index()]
        one = jax.sharding.SingleDeviceSharding(mine[0])
        self.one = one
        self._ask = jax.jit(self._ask_fn, in_shardings=one, out_shardings=one)
        self._draw = jax.jit(self._draw_fn, static_argnums=1, in_shardings=rep,
                             out_shardings=rep)
        self._trials = jax.jit(self._trials_fn, in_shardings=rep, out_shardings=rep)
        # An episode's (table, push) pairs never change: placed once, not every episode.
        self._pairs = self._to_mesh(self._episode_pairs())
        self._tell = jax.jit(self._tell_fn, in_shardings=one, out_shardings=one)
        if self.multiprocess:      # the mesh's programs entered together (distributed.py)
            self._draw = distributed.Lockstep(self._draw, "draw", static_argnums=(1,))
            self._trials = distributed.Lockstep(self._trials, "trials")
        # train.validation=region: the region grid at the validation dt, in its own env and
        # program (one table against the grid's pushes).
        self.val_env = self.val_grid = None
        t = cfg.train
        if t.select_best and t.validation == "region":
            vdt = t.validation_dt_s or cfg.sim.dt_s
            if vdt == cfg.sim.dt_s:
                self.val_env = self.env
            else:
                vcfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, dt_s=vdt))
                self.val_env = PushRecoveryEnv(vcfg, robot_lib.load(
                    cfg.robot, dt_s=vdt, leg_contacts=cfg.sim.leg_contacts))
            self.val_grid = runs.region_grid(cfg, self.val_env)
            self._val_trials = jax.jit(self._val_trials_fn, in_shardings=rep,
                                       out_shardings=rep)
            if self.multiprocess:
                self._val_trials = distributed.Lockstep(self._val_trials, "validation")
        # K settings of (σ, learning rate) in lockstep: one program, the same pushes and
        # perturbation draws for every setting (common random numbers across the sweep).
        self.sweep_step = jax.jit(jax.vmap(self._train_step_fn, in_axes=(0, 0, None)),
                                  in_shardings=rep, out_shardings=rep)

    def _to_mesh(self, tree):
        """`tree` replicated on the mesh. Across processes each one places its own copy
        on its own devices (every process holds the same numbers)."""
        if not self.multiprocess:
            return jax.device_put(tree, self.replicated)
        rep = self.replicated

        def put(x):
            x = np.asarray(x) if not isinstance(x, jax.Array) else x
            return jax.make_array_from_single_device_arrays(
                np.shape(x), rep, [jax.device_put(x, d) for d in rep.addressable_devices])
        return jax.tree.map(put, tree)

    def _to_one(self, tree):
        """`tree` (replicated on the mesh) on this process's optimiser device."""
        if self.multiprocess:
            tree = jax.tree.map(lambda x: x.addressable_data(0), tree)
        return jax.device_put(tree, self.one)

    @property
    def trials_per_episode(self) -> int:
        """Trials the optimiser sees per episode (the current table's are extra)."""
        return self.cfg.es.candidates * self.cfg.es.pushes

    def init(self) -> es.ESState:
        return self.place(es.init(self.strategy, self.x0, self.hyper, self.scale, self.lower,
                                  self.upper))

    def checkpoint_template(self):
        """The structure a checkpoint holds: the ES state, and with `train.select_best`
        the best validated table too (`Best`)."""
        state = self.init()
        if self.cfg.train.select_best:
            return state, Best(state.mean, jnp.float32(0), jnp.int32(0), jnp.float32(0))
        return state

    def place(self, tree):
        """`tree` on the optimiser's device, as `train_step` takes and returns it (a state
        made elsewhere, e.g. loaded from a checkpoint, would otherwise compile it again)."""
        return jax.device_put(tree, self.one)

    def compilations(self) -> int:
        """Compilations of `train_step`'s MJX-free and MJX programs so far (3 once it has
        run: ask, trials, tell; validation reuses the trials' program)."""
        return sum(f._cache_size() for f in (self._ask, self._trials, self._tell))

    @property
    def validation_size(self) -> int:
        """Pushes of the validation set: as many trials as an episode runs, (C + 1) P, so
        that validation runs through the episode's own compiled trial program. (The
        episode's program's trial count: `evaluate` blocks by it.)"""
        return (self.cfg.es.candidates + 1) * self.cfg.es.pushes

    @property
    def validation_pushes_count(self) -> int:
        """Trials of one validation: `validation_size`, or the region grid's pushes."""
        if self.val_grid is None:
            return self.validation_size
        g = self.val_grid
        return len(g.phases) * len(g.directions_deg) * len(g.magnitudes_ns)

    def validation_pushes(self, seed: int) -> trial.Pushes:
        """The fixed validation set of a run: `validation_size` pushes from the training
        distribution, drawn once from the seed with a key no episode uses; or with
        train.validation=region the region grid's pushes (at the validation dt)."""
        if self.val_grid is not None:
            return self._to_mesh(trial.region_pushes(self.val_env, self.val_grid))
        key = jax.random.fold_in(jax.random.PRNGKey(seed), VALIDATION_STREAM)
        return self._draw(self._to_mesh(key), self.validation_size)

    def validation_areas(self, state: es.ESState, pushes: trial.Pushes) -> dict:
        """train.validation=region: {walk: area, N^2 s^2} of the current table's region on
        the validation grid (`Grid.walks`: standing and walking when mixed)."""
        res = self._val_trials(self._to_mesh(state.mean), pushes)
        g = self.val_grid
        shape = (len(g.phases), len(g.directions_deg), len(g.magnitudes_ns))
        region = trial.region_of(g, ~np.asarray(res.fell).reshape(shape))
        return runs.walk_areas(region, g.walks(self.val_env))

    def validate(self, state: es.ESState, pushes: trial.Pushes) -> float:
        """The current table's (`state.mean`) validation score, higher is better: its mean
        fitness on the validation `pushes` (one table against every push, through the
        episode's trial program), or with train.validation=region the sum over walks of its
        region's area (`validation_areas`)."""
        if self.val_grid is not None:
            return float(sum(self.validation_areas(state, pushes).values()))
        c, v = self.cfg.es.candidates, self.validation_size
        cand = jnp.broadcast_to(state.mean, (c,) + state.mean.shape)
        pairs = (jnp.full((v,), c, jnp.int32), jnp.arange(v, dtype=jnp.int32))
        res = self._trials(self._to_mesh((cand, state.mean)), pushes,
                           *self._to_mesh(pairs))
        if self.multiprocess:       # on the host: an eager op on the mesh is a collective
            return float(np.mean(np.asarray(res.fitness), dtype=np.float32))
        return float(jnp.mean(res.fitness))

    def evaluate(self, tables: policy.TableParams, pushes: trial.Pushes,
                 on_block: Callable[[int, int], None] | None = None) -> trial.TrialResult:
        """Every table of `tables` (leading axis N) against every push of `pushes` (M): a
        TrialResult of (N, M) arrays, as `trial.evaluate` gives, but through the episode's
        own compiled trial program, so it compiles nothing (`trial.stability_region`'s
        `evaluate_fn`: the final region of `finish`, the notebooks' sweeps).

        The N x M pairs run in blocks of `validation_size` trials, each block's tables in
        the program's C + 1 table slots; the last block repeats its last pair. A trial's
        result does not depend on the others of its block, but XLA may round its last bits
        differently from `trial.evaluate`'s program (`trial.evaluate_sharded`).
        `on_block(pairs done, pairs)` is called after each block (a progress bar).
        """
        flat = np.asarray(jax.vmap(lambda t: ravel_pytree(t)[0])(tables))
        if flat.ndim != 2 or flat.shape[1] != self.x0.size:
            raise ConfigError(f"Trainer.evaluate: tables of {flat.shape[1:]} numbers, this "
                              f"trainer's table has {self.x0.size}")
        n, m = flat.shape[0], int(pushes.impulse_ns.shape[0])
        if n == 0 or m == 0:
            raise ConfigError(f"Trainer.evaluate: {n} tables x {m} pushes, nothing to run")
        slots, v = self.cfg.es.candidates + 1, self.validation_size
        ti, pi = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
        parts, b = [], 0
        while b < n * m:
            # The next block: up to v pairs (table-major) whose tables fit the slots.
            e = min(b + v, n * m)
            while np.unique(ti[b:e]).size > slots:
                e -= 1
            used, slot = np.unique(ti[b:e], return_inverse=True)
            rows = flat[np.resize(used, slots)]          # unused slots repeat a table
            k = np.resize(np.arange(b, e), v)            # padded: the last pair repeated
            k[e - b:] = e - 1
            idx = np.resize(slot, v)
            idx[e - b:] = slot[-1]
            block = jax.tree.map(lambda x: jnp.asarray(x)[pi[k]], pushes)
            res = self._trials(self._to_mesh((rows[:-1], rows[-1])), self._to_mesh(block),
                               *self._to_mesh((np.asarray(idx, np.int32),
                                               np.arange(v, dtype=np.int32))))
            parts.append(jax.tree.map(lambda x, c=e - b: np.asarray(x)[:c], res))
            b = e
            if on_block is not None:
                on_block(b, n * m)
        return jax.tree.map(lambda *x: np.concatenate(x).reshape((n, m) + x[0].shape[1:]),
                            *parts)

    def evaluate_val(self, tables: policy.TableParams, pushes: trial.Pushes
                     ) -> trial.TrialResult:
        """train.validation=region: every table of `tables` (axis N) against the validation
        grid's `pushes` (M), one table at a time through the validation program: (N, M)."""
        flat = np.asarray(jax.vmap(lambda t: ravel_pytree(t)[0])(tables))
        parts = [jax.tree.map(np.asarray, self._val_trials(
            self._to_mesh(np.asarray(row)), pushes)) for row in flat]
        return jax.tree.map(lambda *x: np.stack(x), *parts)

    def table(self, state: es.ESState) -> policy.TableParams:
        return policy.project(self.unravel(state.mean))

    def train_step(self, state: es.ESState, hyper: es.ESHyper, key):
        """One episode: (new state, EpisodeMetrics). Three jitted programs, each compiled
        once: ask (one device), the trials (the mesh), tell (one device)."""
        k_ask, k_push = jax.random.split(key)
        cand = self._ask(state, hyper, k_ask)
        trials = self._trials(self._to_mesh((cand, state.mean)),
                              self._draw(self._to_mesh(k_push), self.cfg.es.pushes),
                              *self._pairs)
        return self._tell(state, cand, self._to_one(trials), hyper)

    # The three stages as pure functions; `_train_step_fn` chains them in one program
    # (sweep_step vmaps it over settings).
    def _ask_fn(self, state, hyper, k_ask):
        return es.ask(self.strategy, state, k_ask, hyper)               # (C, n)

    def _draw_fn(self, key, n: int):
        """n pushes from the training distribution, padded (repeated) to the trial
        program's `validation_size` pushes."""
        e = self.cfg.es
        pushes = trial.draw_pushes(self.env, key, n, e.impulse_min_ns, e.impulse_max_ns)
        v = self.validation_size
        return jax.tree.map(lambda x: jnp.resize(x, (v,) + x.shape[1:]), pushes)

    def _episode_pairs(self):
        """(table, push) indices of an episode: every table of (C candidates, the mean)
        against each of the first P pushes."""
        p = self.cfg.es.pushes
        idx = np.arange((self.cfg.es.candidates + 1) * p)
        return np.asarray(idx // p, np.int32), np.asarray(idx % p, np.int32)

    def _trials_fn(self, cand_mean, pushes, table_index, push_index):
        """The flat trials (a TrialResult of (N,) arrays) of the given (table, push) pairs;
        tables are the C candidates then the mean."""
        cand, mean = cand_mean
        tables = jax.vmap(self.unravel)(jnp.concatenate([cand, mean[None]]))
        return trial.evaluate_pairs(self.env, tables, pushes, table_index, push_index,
                                    self.mesh, self.shards)

    def _val_trials_fn(self, mean, pushes):
        """The validation env's trials of one table (flat `mean`) against every push."""
        n = int(pushes.impulse_ns.shape[0])
        tables = jax.vmap(self.unravel)(mean[None])
        return trial.evaluate_pairs(self.val_env, tables, pushes, jnp.zeros(n, jnp.int32),
                                    jnp.arange(n, dtype=jnp.int32), self.mesh, self.shards)

    def _tell_fn(self, state, cand, trials, hyper):
        shape = (self.cfg.es.candidates + 1, self.cfg.es.pushes)   # (C + 1, P)
        fit, fell = (jnp.mean(x.reshape(shape), axis=1)
                     for x in (trials.fitness, trials.fell.astype(jnp.float32)))
        visited = jnp.any(trials.visited.reshape(shape + trials.visited.shape[1:]),
                          axis=1)                                         # (C+1, k, 2)
        entries = None
        if self.cfg.es.visited_only:
            spec = self.cfg.table
            entries = jax.vmap(lambda v: ravel_pytree(policy.entries_of_cells(spec, v))[0])(
                visited[:-1])
        new = es.tell(self.strategy, state, cand, fit[:-1], hyper, entries)
        return new, EpisodeMetrics(fit[-1], fell[-1], jnp.mean(fit[:-1]), jnp.max(fit[:-1]),
                                   jnp.mean(fell[:-1]), jnp.mean(jnp.any(visited, axis=0)))

    def _train_step_fn(self, state, hyper, key):
        k_ask, k_push = jax.random.split(key)
        cand = self._ask_fn(state, hyper, k_ask)
        return self._tell_fn(state, cand, self._trials_fn(
            (cand, state.mean), self._draw_fn(k_push, self.cfg.es.pushes), *self._pairs),
            hyper)


# The validation set's key stream: fold_in(PRNGKey(seed), this) is never an episode's key
# (episodes fold in 0 .. episodes - 1).
VALIDATION_STREAM = 2**31 - 1


def episode_key(seed: int, episode: int):
    return jax.random.fold_in(jax.random.PRNGKey(seed), episode)


# --- the run on disk --------------------------------------------------------------------

CHECKPOINT = folder.CHECKPOINT
METRIC_FIELDS = ("episode", "fitness", "fall_rate", "fitness_mean", "fitness_best",
                 "candidate_fall_rate", "trials_per_s", "wall_s", "validation_fitness",
                 "cells_visited", "validation_area_ns2", "validation_stand_ns2",
                 "validation_walk_ns2")


class Best(NamedTuple):
    """The best table so far on the validation set (`train.select_best`)."""

    mean: jnp.ndarray       # flat table vector
    fitness: jnp.ndarray    # its mean validation fitness
    episode: jnp.ndarray    # episodes trained when it was scored (0: the start)
    start: jnp.ndarray      # the starting table's validation fitness


class RunResult(NamedTuple):
    trainer: Trainer
    cfg: Config                       # the run's (the trainer's, but for train.episodes)
    state: es.ESState
    rows: list
    wall_s: float
    compile_s: float
    best: Best | None = None          # None unless train.select_best

    @property
    def learned(self):
        """The table the run hands over: the best validated one, else the last."""
        if self.best is not None:
            return self.trainer.table(self.state._replace(mean=self.best.mean))
        return self.trainer.table(self.state)


def train(cfg: Config, out: str | os.PathLike, seed: int = 0, resume: bool = False,
          stop_after: int | None = None, progress: bool = True, robot=None,
          on_episode: Callable[[dict], None] | None = None,
          trainer: Trainer | None = None, overwrite: bool = False,
          stages: folder.Stages | None = None,
          group: distributed.Group = distributed.SINGLE) -> RunResult:
    """Run (or resume) the episode loop, writing metrics and checkpoints under `out`.

    A folder that holds a run is refused (ConfigError) unless `resume` (go on from its
    checkpoint: CheckpointError without one, or of another config or seed) or `overwrite`
    (its files removed first, as before any new run). A resumed run removes its finish's
    files (`folder.FINAL`): `finish` writes them again. `stop_after` ends the loop after
    that many episodes in total (as if interrupted); the checkpoint then holds the state
    reached. A resume may raise `train.episodes` (the only field it may change,
    `checkpoint.same_run`) to go on past a finished run; the rows' wall clock counts on
    from the earlier calls. Pass a `trainer` built for the same `cfg` to reuse its compiled
    `train_step`; `stages` prints a line as each stage starts.

    With several processes (`group`, `distributed.initialize`), every process calls this
    with the same arguments: process 0 alone checks, reads and writes `out` (a resume's
    state is sent from it to the others), every process runs its share of each episode's
    trials, and a check that fails on process 0 stops all of them (DistributedError).
    """
    t_start = time.perf_counter()
    say = stages or folder.Stages("train", enabled=False)
    out = Path(out)
    cfg_json = config_lib.to_json(cfg)
    ckpt = out / CHECKPOINT

    def check():
        folder.check_mode(out, resume, overwrite)
        runs.check_out_dir(out)
        _check_resume(cfg, cfg_json, ckpt if resume else None, trainer, seed)  # no compile
        folder.clear(out, folder.FINAL if resume else folder.RUN_FILES)
    _on_writer(group, "the run folder", check)
    if trainer is None:
        if robot is None:
            say("loading the model")
            robot = robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s, leg_contacts=cfg.sim.leg_contacts)
        say("building the env and its start states (compiled, or loaded from the cache)")
        trainer = Trainer(cfg, robot)
    val_pushes = trainer.validation_pushes(seed) if cfg.train.select_best else None
    state, best, start, rows = _starting_point(trainer, out, ckpt, cfg_json, resume, group)
    if rows:     # wall clock counts on from the run's earlier calls
        t_start -= rows[-1]["wall_s"]
    t_val0 = time.perf_counter()
    if val_pushes is not None and best is None:
        # The start, scored before any episode: the table to beat. (The first call of the
        # trial program: its compile is counted in `compile_s` with the first episode's.)
        say("scoring the start on the validation pushes (the trial program: compiled, or "
            "loaded from the cache)")
        best = _scored_start(trainer, state, val_pushes)
    t_val0 = time.perf_counter() - t_val0
    if group.writer:
        folder.write_text_atomic(out / folder.CONFIG, cfg_json)
    end = cfg.train.episodes if stop_after is None else min(stop_after, cfg.train.episodes)
    spent = budget_spent(cfg, rows)    # a resume of a run its budget ended: no episode
    if group.count > 1:                 # process 0's rows decide
        spent = group.broadcast_text("spent" if spent else "") == "spent"
    if spent:
        end = start
    if start < end:
        say(f"episodes {start + 1}-{end} of {cfg.train.episodes} (the first compiles its "
            f"programs, or loads them from the cache)")
    bar = (tqdm(total=cfg.train.episodes, initial=start, unit="ep", dynamic_ncols=True)
           if progress else None)
    compile_s = 0.0
    n_trials = trainer.trials_per_episode + cfg.es.pushes
    log_ctx = (runs.MetricsLog(out, METRIC_FIELDS, rows) if group.writer
               else contextlib.nullcontext(None))
    with log_ctx as log:
        for ep in range(start, end):
            t0 = time.perf_counter()
            state, m = trainer.train_step(state, trainer.hyper, episode_key(seed, ep))
            m = jax.tree.map(float, jax.device_get(m))
            dt = time.perf_counter() - t0
            if ep == start:
                compile_s = dt + t_val0
            done = ep + 1
            budget = cfg.train.time_budget_s
            spent = budget is not None and time.perf_counter() - t_start >= budget
            if budget is not None and group.count > 1:     # process 0's clock decides
                spent = bool(group.broadcast(np.asarray(spent)))
            keep = done % cfg.train.checkpoint_every == 0 or done == end or spent
            val = {}
            if keep and val_pushes is not None:
                val, best = _validated(trainer, state, val_pushes, best, done)
            row = dict(episode=ep, **m._asdict(), trials_per_s=n_trials / dt,
                       wall_s=time.perf_counter() - t_start, **_validation_row(val))
            rows.append(row)
            if log is not None:
                log.write(row)
            if bar is not None:
                _show(bar, m, n_trials / dt)
            if on_episode is not None:
                on_episode(row)
            if keep and group.writer:
                _keep(out, cfg, trainer, state, best, done, seed)
            if spent:
                say(f"train.time_budget_s={budget:g} spent after episode {done}")
                break
    if bar is not None:
        bar.close()
    return RunResult(trainer, cfg, state, rows, time.perf_counter() - t_start, compile_s, best)


def compile_note() -> Callable[[], str]:
    """A `folder.Stages` note: how many XLA programs were compiled and how many loaded from
    JAX's persistent cache since the last call ("" for none). Listens to JAX's monitoring
    events from the first call on (programs too small for the cache are not counted)."""
    events = {"/jax/compilation_cache/compile_requests_use_cache": "asked",
              "/jax/compilation_cache/cache_hits": "cached"}
    count = {"asked": 0, "cached": 0}

    def listen(event, **_):
        if event in events:
            count[events[event]] += 1

    jax.monitoring.register_event_listener(listen)
    seen = dict(count)

    def note() -> str:
        cached = count["cached"] - seen["cached"]
        compiled = count["asked"] - seen["asked"] - cached
        seen.update(count)
        said = ([f"{compiled} compiled"] * bool(compiled)
                + [f"{cached} from the cache"] * bool(cached))
        return f"programs: {', '.join(said)}" if said else ""
    return note


def _check_resume(cfg: Config, cfg_json: str, ckpt: Path | None,
                  trainer: Trainer | None, seed: int | None = None) -> None:
    """Refuse, before anything compiles, a checkpoint `ckpt` (None: a fresh run) that is
    missing, of another config or seed, or past `train.episodes`, and a `trainer` built for
    another config."""
    if ckpt is not None:
        if not ckpt.is_file():
            try:
                folder.check_resumable(ckpt.parent, ckpt.name)
            except ConfigError as err:
                raise checkpoint.CheckpointError(str(err)) from None
        reached = checkpoint.check_config(ckpt, cfg_json, seed)
        if reached > cfg.train.episodes:
            raise ConfigError(f"train.episodes={cfg.train.episodes} is fewer than the "
                              f"{reached} episodes {ckpt} has reached")
    if trainer is not None and not checkpoint.same_run(config_lib.to_json(trainer.cfg),
                                                       cfg_json):
        raise ConfigError("train: the trainer passed in was built for another config")


def _starting_point(trainer: Trainer, out: Path, ckpt: Path, cfg_json: str, resume: bool,
                    group: distributed.Group = distributed.SINGLE):
    """(state, best, first episode, metrics rows before it): the fresh start, or with
    `resume` the checkpoint's state (and best validated table) and the rows it had. With
    several processes, process 0 reads the checkpoint and sends (state, best, episode) to
    the others (their rows: none, they write no metrics)."""
    if not resume:
        return trainer.init(), None, 0, []
    template = trainer.checkpoint_template()
    loaded, start, rows = template, 0, []      # the others': filled by process 0's

    def read():
        nonlocal loaded, start, rows
        loaded, start = checkpoint.load(ckpt, template, cfg_json)
        rows = [r for r in runs.read_metrics(out) if r["episode"] < start]
    _on_writer(group, "the checkpoint", read)
    if group.count > 1:
        loaded, start = group.broadcast((jax.device_get(loaded), np.asarray(start)))
        loaded = jax.tree.map(jnp.asarray, loaded)
    state, best = loaded if trainer.cfg.train.select_best else (loaded, None)
    return trainer.place(state), best, int(start), rows


def _on_writer(group: distributed.Group, stage: str, fn: Callable[[], None]) -> None:
    """`fn()` (checks of the run folder) on process 0 only; with several processes every
    process then learns whether it failed (DistributedError with its line), before anything
    compiles. One process: `fn()`, its errors as they are."""
    if group.count == 1:
        fn()
        return
    error = None
    if group.writer:
        try:
            fn()
        except (ConfigError, checkpoint.CheckpointError, OSError) as err:
            error = str(err)
    group.agree(stage, error)


def _scored_start(trainer: Trainer, state: es.ESState, pushes: trial.Pushes) -> Best:
    """The start's validation score: the table to beat."""
    v0 = jnp.float32(_validation(trainer, state, pushes)["score"])
    return Best(state.mean, v0, jnp.int32(0), v0)


def _validation(trainer: Trainer, state: es.ESState, pushes: trial.Pushes) -> dict:
    """{"score": the validation score, and with train.validation=region each walk's area}."""
    if trainer.val_grid is None:
        return {"score": trainer.validate(state, pushes)}
    areas = trainer.validation_areas(state, pushes)
    return {"score": float(sum(areas.values())), **areas}


def _validation_row(val: dict) -> dict:
    """A metrics row's validation fields from `_validation`'s dict ({}: not validated)."""
    region = len(val) > 1
    walk = val.get("forward", val.get("inplace"))
    return {"validation_fitness": None if region else val.get("score"),
            "validation_area_ns2": val["score"] if region else None,
            "validation_stand_ns2": val.get("stop"), "validation_walk_ns2": walk}


def _show(bar, m: EpisodeMetrics, trials_per_s: float) -> None:
    bar.set_postfix(fitness=f"{m.fitness:.3f}", falls=f"{m.fall_rate:.0%}",
                    trials_s=f"{trials_per_s:.0f}")
    bar.update(1)


def _validated(trainer: Trainer, state: es.ESState, pushes: trial.Pushes, best: Best,
               done: int) -> tuple[dict, Best]:
    """(the current table's validation (`_validation`), the best table so far with it)."""
    val = _validation(trainer, state, pushes)
    if val["score"] > float(best.fitness):
        best = best._replace(mean=state.mean, fitness=jnp.float32(val["score"]),
                             episode=jnp.int32(done))
    return val, best


def _keep(out: Path, cfg: Config, trainer: Trainer, state: es.ESState, best: Best | None,
          done: int, seed: int | None = None) -> None:
    """The table after `done` episodes, exported (stability_region.py --params takes it:
    what the region-against-budget curves are drawn from), then the checkpoint: a kill
    between the two leaves the earlier checkpoint, whose resume writes that snapshot again,
    the same."""
    export.save(runs.snapshot_path(out, episode=done), cfg, trainer.env.robot,
                trainer.table(state))
    checkpoint.save(out / CHECKPOINT, (state, best) if best is not None else state, done,
                    config_lib.to_json(cfg), seed)


class SweepResult(NamedTuple):
    hypers: es.ESHyper          # (K,) the settings
    state: es.ESState           # (K, ...) their final states
    rows: list                  # rows[k]: metric dicts per episode, as in metrics.jsonl
    wall_s: float


def sweep(trainer: Trainer, sigmas, learning_rates, episodes: int, seed: int = 0,
          progress: bool = False) -> SweepResult:
    """Train K = len(sigmas) tables side by side, setting k with (sigmas[k],
    learning_rates[k]), in one vmapped `train_step` per episode: every setting faces the
    same pushes. Nothing is written to disk; `trainer.table` of `state` slices gives the
    tables (`sweep_tables`)."""
    sig = np.asarray(sigmas, np.float32).reshape(-1)
    lr = np.asarray(learning_rates, np.float32).reshape(-1)
    if sig.shape != lr.shape or sig.size < 1:
        raise ConfigError(f"sweep: need as many sigmas as learning rates, got {sig.size} "
                          f"and {lr.size}")
    if not (np.all(np.isfinite(sig)) and np.all(sig > 0) and np.all(np.isfinite(lr))
            and np.all(lr > 0)):
        raise ConfigError("sweep: sigmas and learning rates must be finite and > 0")
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ConfigError(f"sweep: episodes must be a positive integer, got {episodes!r}")
    hypers = es.ESHyper(jnp.asarray(sig), jnp.asarray(lr))
    state = jax.device_put(jax.vmap(lambda h: es.init(trainer.strategy, trainer.x0, h,
                                                      trainer.scale, trainer.lower,
                                                      trainer.upper))(hypers),
                           trainer.replicated)
    rows: list[list[dict]] = [[] for _ in sig]
    n_trials = sig.size * (trainer.trials_per_episode + trainer.cfg.es.pushes)
    t_start = time.perf_counter()
    bar = None
    if progress:
        bar = tqdm(total=episodes, unit="ep", dynamic_ncols=True)
    for ep in range(episodes):
        t0 = time.perf_counter()
        state, m = trainer.sweep_step(state, hypers, episode_key(seed, ep))
        m = jax.tree.map(np.asarray, jax.device_get(m))
        dt = time.perf_counter() - t0
        for k in range(sig.size):
            rows[k].append(dict(episode=ep, **{f: float(v[k]) for f, v in m._asdict().items()},
                                trials_per_s=n_trials / dt,
                                wall_s=time.perf_counter() - t_start))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return SweepResult(hypers, state, rows, time.perf_counter() - t_start)


def sweep_tables(trainer: Trainer, result: SweepResult) -> policy.TableParams:
    """The K learned tables of a sweep, stacked (leading axis K)."""
    return jax.vmap(trainer.table)(result.state)


def held_entries(cfg: Config, start: policy.TableParams) -> np.ndarray:
    """(table shape) bool: the entries the optimiser leaves at their start. Those of the
    controllers left out of es.learn, of the cells whose walk state is left out of
    es.learn_ws, and with es.hold_off the inputs the start leaves off (saturation 0); a
    held entry's four numbers (deadband, gain, punch, saturation) are all held."""
    e = cfg.es
    held = np.zeros(policy.shape(cfg.table), bool)
    for i, c in enumerate(policy.CONTROLLERS):
        if c not in e.learn:
            held[..., i, :, :] = True
    for i, w in enumerate(config_lib.WS_NAMES):
        if w not in e.learn_ws:       # cells are (imu, gyro, foot, ws, ps_hip, ps_step)
            held[:, :, :, i] = True
    if e.hold_off:
        held |= np.asarray(start.saturation) == 0
    return held


def finish(run: RunResult, out: str | os.PathLike, seed: int, figure: bool = True,
           stages: folder.Stages | None = None,
           group: distributed.Group = distributed.SINGLE) -> dict:
    """Export the table, compare regions (none / default / learned), write summary.json
    (last: `folder.FINAL`). With `stages`, a line per stage and a bar over the region's
    blocks of trials. With several processes every process runs the region's trials and
    returns the summary; process 0 alone writes (and scores MuJoCo C)."""
    out = Path(out)
    say = stages or folder.Stages("train", enabled=False)
    trainer, cfg, rows = run.trainer, run.cfg, run.rows
    learned = run.learned
    if group.writer:
        say(f"writing the export ({runs.PARAMS})")
        export.save(out / runs.PARAMS, cfg, trainer.env.robot, learned)
    tables = runs.reference_tables(cfg, trainer.env.spec.scale)
    start = {"default": "default", "zeros": "none"}.get(cfg.train.init, "start")
    if start == "start":                       # an export's table: scored as well
        tables["start"] = start_table(cfg, trainer.env.spec.scale)
    # The region at the validation's dt when it has one (train.validation=region: the
    # scoring dt), through its program; else at the training dt, through the episodes'.
    env = trainer.env if trainer.val_env is None else trainer.val_env
    grid = runs.region_grid(cfg, env)
    n_push = len(grid.phases) * len(grid.directions_deg) * len(grid.magnitudes_ns)
    say(f"final region: {len(tables) + 1} tables x {n_push} pushes "
        f"({len(grid.phases)} phase(s) x {len(grid.directions_deg)} directions x "
        f"{len(grid.magnitudes_ns)} magnitudes)")
    bar = (tqdm(total=(len(tables) + 1) * n_push, unit="trial", dynamic_ncols=True)
           if say.enabled else None)

    def on_block(done, total):
        bar.update(done - bar.n)

    # Through the episodes' own trial program (on the whole mesh): no compile of its own.
    evaluate_fn = (trainer.evaluate if bar is None
                   else functools.partial(trainer.evaluate, on_block=on_block))
    if trainer.val_env is not None:
        def evaluate_fn(tables, pushes):
            res = trainer.evaluate_val(tables, pushes)
            if bar is not None:
                on_block(bar.total, bar.total)
            return res
    try:
        regions, region_s = runs.final_regions(env, grid, tables, learned, evaluate_fn)
    finally:
        if bar is not None:
            bar.close()
    if not group.writer:         # its share of the region's trials is done; no file
        return {"process": group.index, "processes": group.count}
    summary = {
        "episodes": len(rows),
        "trials_per_episode": trainer.trials_per_episode,
        **runs.grid_scores(regions, start),
        **runs.first_last(rows, {"episode_fitness": "fitness",
                                 "episode_fall_rate": "fall_rate"}),
        "wall_s": round(run.wall_s, 2),
        "first_episode_s": round(run.compile_s, 2),
        "region_s": round(region_s, 2),
        **runs.machine(trainer.mesh.devices.size),
        "processes": group.count,
        "seed": seed,
        "robot": trainer.env.spec.description.name,
        "walk": cfg.env.walk,
        "region_dt_s": env.cfg.sim.dt_s,
        **runs.region_summary(regions, grid, grid.walks(env)),
        "params": str(out / runs.PARAMS),
    }
    if cfg.train.time_budget_s is not None:
        summary["time_budget_s"] = cfg.train.time_budget_s
    if run.best is not None:
        summary["validation"] = validation_summary(run)
    if cfg.train.mujoco_dt_s is not None:
        grids = mujoco_grids(grid, env)
        n = sum(len(g.phases) for g in grids.values()) * len(grid.directions_deg) * len(
            grid.magnitudes_ns)
        say(f"the learned table in MuJoCo C at dt {cfg.train.mujoco_dt_s:g}: {n} trials, "
            f"one process per walk phase")
        t0 = time.perf_counter()
        mj = evaluate.mujoco_export_regions(out / runs.PARAMS, grids, cfg.train.mujoco_dt_s)
        summary["mujoco"] = {"dt_s": cfg.train.mujoco_dt_s,
                             "area_ns2": {w: round(a, 4) for w, a in mj.area_ns2.items()},
                             "unstable_trials": mj.unstable_trials,
                             "wall_s": round(time.perf_counter() - t0, 2)}
    say("writing summary.json" + (" and stability_region.png" if figure else ""))
    return runs.write_summary(out, summary, regions if figure else None,
                              f"Stability region ({cfg.env.walk}), {len(rows)} episodes")


def mujoco_grids(grid: trial.Grid, env: PushRecoveryEnv) -> dict:
    """{walk: the MuJoCo C grid} of the final region's `grid` on `env`: each walk's phases
    as its own env numbers its start states (env.walk=mixed: the walking env's are one
    less than the mixed env's)."""
    out = {}
    for w, idx in grid.walks(env).items():
        phases = [grid.phases[i] for i in idx]
        if env.mixed and w != "stop":
            phases = [p - 1 for p in phases]
        out[w] = grid._replace(phases=tuple(phases))
    return out


def budget_spent(cfg: Config, rows: list[dict]) -> bool:
    """Whether `train.time_budget_s` ended the run whose metric rows these are: its last
    row is past the budget, short of `train.episodes`. (Every process of a run reads process
    0's answer: the rows are its.)"""
    b = cfg.train.time_budget_s
    return (b is not None and bool(rows) and len(rows) < cfg.train.episodes
            and rows[-1]["wall_s"] >= b)


def finished_summary(cfg: Config, out: str | os.PathLike, seed: int) -> dict | None:
    """The summary.json of the finished run in `out` (its checkpoint at `train.episodes`,
    or where `train.time_budget_s` ended it, of this config and seed, and its finish
    complete), or None: a resume of it has
    nothing to train, and would compute the same. Refuses (CheckpointError) as a resume
    would."""
    out = Path(out)
    reached = checkpoint.check_config(out / CHECKPOINT, config_lib.to_json(cfg), seed)
    try:
        summary = json.loads((out / runs.SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    ended = reached == cfg.train.episodes or budget_spent(   # its episodes, or its budget
        cfg, [r for r in runs.read_metrics(out) if r["episode"] < reached])
    if (ended and isinstance(summary, dict)
            and summary.get("episodes") == reached and summary.get("seed") == seed
            and (out / runs.PARAMS).is_file()):
        return summary
    return None


def validation_summary(run: RunResult) -> dict:
    """summary.json's "validation": the start's, the best and the last validation fitness
    (`train.select_best`), and the episode of the best."""
    b, t = run.best, run.trainer
    if t.val_grid is not None:
        last = [r for r in run.rows if r.get("validation_area_ns2") is not None]
        g = t.val_grid
        return {
            "measure": "region",
            "dt_s": t.val_env.cfg.sim.dt_s,
            "pushes": t.validation_pushes_count,
            "grid": {"directions": len(g.directions_deg), "magnitudes": len(g.magnitudes_ns),
                     "max_ns": max(g.magnitudes_ns), "phases": list(g.phases)},
            "area_ns2_start": round(float(b.start), 4),
            "area_ns2_best": round(float(b.fitness), 4),
            "best_episode": int(b.episode),
            "area_ns2_last": round(float(last[-1]["validation_area_ns2"]), 4) if last else None,
        }
    last = [r["validation_fitness"] for r in run.rows
            if r.get("validation_fitness") is not None]
    return {
        "measure": "pushes",
        "pushes": t.validation_size,
        "fitness_start": round(float(b.start), 4),
        "fitness_best": round(float(b.fitness), 4),
        "best_episode": int(b.episode),
        "fitness_last": round(float(last[-1]), 4) if last else None,
    }
