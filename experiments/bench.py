"""Throughput on one machine: bare MJX physics, full push trials, the MuJoCo C peer.

    python experiments/bench.py                         # a GPU: 4,096, 16,384, 65,536 worlds
    python experiments/bench.py --sizes 256 --json      # a 2-core CPU: a few minutes
    python experiments/bench.py --robot op3 --sizes 256 --json

Per size N (worlds):
  bare   `jit(vmap(scan(mjx.step)))` on the robot's MJCF, constant controls (the standing
         pose's gravity-compensation torques), one trial's length of physics steps;
  trial  full push trials (`trial.evaluate`: walk + recovery + table policy + sensors +
         physics), 16 candidate tables x N/16 pushes, physics steps/s and trials/s;
  ppo    with --ppo-env: the same env as Brax's PPO trains it (`ppo.wrap_for_training`:
         auto-reset with a new push, episode counters), N envs stepped one trial's ticks
         with random actions, physics steps/s (what PPO's env steps cost against trials).
Once: the CPU peer (MuJoCo C through `mujoco.rollout` on all host cores, same model, dt and
steps), compile times of the trial and of `train_step` (at the `gpu` preset's shapes, or the
smallest size on a CPU), peak device memory, and with --preset-episodes the wall time of the
`gpu` training preset including compile. Timings are taken after a warm-up call, with
`jax.block_until_ready`; the first call's time, minus one warm call, is the compile time.

--json prints one JSON object: device, cpu_rollout_steps_per_s, rows (size,
bare_steps_per_s, trial_steps_per_s, trials_per_s, overhead = 1 - trial/bare), compile_s,
peak_device_bytes (None on a CPU), peak_host_rss_bytes, preset, robot.
`--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder; the key
`--set robot=...`) chooses the robot, DARwIn-HP by default.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from pushrec_jax import jsonout

CANDIDATES = 16   # tables per trial batch: pushes per table = size / 16


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default=None, metavar="N[,N...]",
                   help="worlds per batch (default: 4096,16384,65536 on a GPU, 256 on a CPU)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed warm calls per measurement (default: 2 on a GPU, 1 on a CPU)")
    p.add_argument("--cpu-worlds", type=int, default=None,
                   help="MuJoCo C rollouts for the CPU peer (default: 64 per host core)")
    p.add_argument("--preset-episodes", type=int, default=None,
                   help="episodes of the `gpu` preset to time (default: 100 on a GPU, 0 = "
                        "skip on a CPU)")
    p.add_argument("--skip", default="", metavar="PART[,PART]",
                   help="leave out parts: bare, trial, cpu, train_step")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value",
                   help="config override for every part and the preset (repeatable), e.g. "
                        "sim.dt_s=0.004")
    p.add_argument("--robot", default=None, metavar="NAME|PATH",
                   help="the robot: a name in assets/robots/ or a robot.json or its folder; "
                        "the same key as --set robot=... (default darwin_hp)")
    p.add_argument("--ppo-env", action="store_true",
                   help="also time the PPO training env at every size (ppo_env_steps_per_s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    from pushrec_jax import config as config_lib
    from pushrec_jax.learn import presets, train

    try:   # bad overrides or robot fail here, before anything compiles
        args.set = [*presets.robot_sets(presets.given_robot(args.robot, args.set)), *args.set]
        args.cfg = config_lib.apply_overrides(config_lib.Config(), args.set).validate()
        train.preset_config("gpu", args.set)
        args.loaded_robot = presets.load_robot(args.cfg.robot, args.cfg.sim.dt_s,
                                               args.cfg.sim.leg_contacts)
    except config_lib.ConfigError as e:
        p.exit(2, f"bench: {e}\n")
    if args.sizes is not None:
        try:
            args.sizes = [int(s) for s in args.sizes.split(",")]
        except ValueError:
            p.exit(2, f"bench: --sizes must be comma-separated integers, got {args.sizes!r}\n")
        bad = [n for n in args.sizes if n < CANDIDATES or n % CANDIDATES]
        if bad:
            p.exit(2, f"bench: every size must be a positive multiple of {CANDIDATES} "
                      f"(candidate tables per batch), got {bad}\n")
    if args.repeats is not None and args.repeats < 1:
        p.exit(2, f"bench: --repeats must be >= 1, got {args.repeats}\n")
    if args.cpu_worlds is not None and args.cpu_worlds < 1:
        p.exit(2, f"bench: --cpu-worlds must be >= 1, got {args.cpu_worlds}\n")
    if args.preset_episodes is not None and args.preset_episodes < 0:
        p.exit(2, f"bench: --preset-episodes must be >= 0, got {args.preset_episodes}\n")
    args.skip = {s for s in args.skip.split(",") if s}
    unknown = args.skip - {"bare", "trial", "cpu", "train_step"}
    if unknown:
        p.exit(2, f"bench: unknown --skip part(s) {sorted(unknown)} (bare, trial, cpu, "
                  f"train_step)\n")
    return args


def _timed(fn, *a, repeats=2):
    """(first call s, best warm call s) of fn(*a), blocking on the result."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*a))
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*a))
        warm.append(time.perf_counter() - t0)
    return first, min(warm)


def gravity_ctrl(robot):
    """Constant controls: the torques that hold the standing keyframe against gravity."""
    import mujoco
    import numpy as np

    m, spec = robot.model, robot.spec
    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_stand
    mujoco.mj_forward(m, d)
    ctrl = np.zeros(m.nu)
    ctrl[spec.actuator_ids] = d.qfrc_bias[m.jnt_dofadr[m.actuator_trnid[spec.actuator_ids, 0]]]
    return np.clip(ctrl, m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])


def bare_physics(robot, n_worlds: int, n_steps: int, repeats: int):
    """(compile s, steps/s) of `jit(vmap(scan(mjx.step)))` with constant controls."""
    import jax
    import jax.numpy as jnp

    from pushrec_jax.sim import physics
    from pushrec_jax.sim import robot as robot_lib

    mjx = robot_lib.mjx()
    model = robot.mjx_model
    d0 = physics.mjx_stand_data(robot).replace(ctrl=jnp.asarray(gravity_ctrl(robot),
                                                                  jnp.float32))
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_worlds,) + x.shape), d0)

    def one(d):
        return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None,
                            length=n_steps)[0].qpos

    roll = jax.jit(jax.vmap(one))
    first, warm = _timed(roll, batch, repeats=repeats)
    return first - warm, n_worlds * n_steps / warm


def push_trials(env, n_worlds: int, repeats: int):
    """(compile s, physics steps/s, trials/s) of full trials, CANDIDATES x pushes."""
    import jax

    from pushrec_jax.control import policy
    from pushrec_jax.task import trial

    base = policy.default_table(env.cfg.table)
    keys = jax.random.split(jax.random.PRNGKey(1), CANDIDATES)
    # Distinct tables (as an ES batch): the default, jittered.
    tables = jax.vmap(lambda k: jax.tree.map(
        lambda x: x * (1 + 0.1 * jax.random.normal(k, x.shape)), base))(keys)
    pushes = trial.draw_pushes(env, jax.random.PRNGKey(2), n_worlds // CANDIDATES, 0.5, 2.5)
    run = jax.jit(lambda t, p: trial.evaluate(env, t, p).fitness)
    first, warm = _timed(run, tables, pushes, repeats=repeats)
    steps = env.n_ticks * env.substeps
    return first - warm, n_worlds * steps / warm, n_worlds / warm


def ppo_env(env, n_worlds: int, repeats: int):
    """(compile s, physics steps/s) of the env as Brax's PPO steps it: wrapped for training
    (auto-reset drawing a new push), `n_worlds` envs, one trial's ticks of random actions."""
    import jax

    from pushrec_jax.learn import ppo

    wrapped = ppo.wrap_for_training(env, episode_length=env.n_ticks)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(3), n_worlds))

    @jax.jit
    def go(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (n_worlds, env.action_size), minval=-1.0, maxval=1.0)
            s = wrapped.step(s, a)
            return s, s.reward
        return jax.lax.scan(body, state, jax.random.split(key, env.n_ticks))[1]

    first, warm = _timed(go, state, jax.random.PRNGKey(4), repeats=repeats)
    return first - warm, n_worlds * env.n_ticks * env.substeps / warm


def cpu_peer(robot, n_worlds: int, n_steps: int):
    """Physics steps/s of MuJoCo C through `mujoco.rollout` on every host core."""
    import mujoco
    import numpy as np
    from mujoco import rollout

    m = robot.model
    nthread = os.cpu_count() or 1
    d = mujoco.MjData(m)
    d.qpos[:] = robot.spec.qpos_stand
    mujoco.mj_forward(m, d)
    spec_full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, spec_full))
    mujoco.mj_getState(m, d, state, spec_full)
    init = np.tile(state, (n_worlds, 1))
    control = np.tile(gravity_ctrl(robot), (n_worlds, n_steps, 1))
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with rollout.Rollout(nthread=nthread) as pool:
        pool.rollout(m, datas, init[:nthread], control[:nthread, :10], nstep=10)   # warm-up
        t0 = time.perf_counter()
        pool.rollout(m, datas, init, control, nstep=n_steps)
        wall = time.perf_counter() - t0
    return n_worlds * n_steps / wall, nthread


def train_step_compile(cfg, robot):
    """(compile s, warm episode s, trials per episode) of `Trainer.train_step` at `cfg`."""
    from pushrec_jax.learn import train

    trainer = train.Trainer(cfg, robot)
    state = trainer.init()
    step = lambda s, k: trainer.train_step(s, trainer.hyper, k)   # noqa: E731
    first, warm = _timed(step, state, train.episode_key(0, 0), repeats=1)
    return first - warm, warm, trainer.trials_per_episode + cfg.es.pushes


def peak_device_bytes():
    """Peak bytes in use on the accelerator (None on a CPU: see peak_host_rss_bytes)."""
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def peak_host_rss_bytes():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024   # Linux: KiB


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    # Compile times are the point here: no persistent cache unless the user asks for one.
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        enable_compilation_cache()
    import jax

    from pushrec_jax.learn import train
    from pushrec_jax.task.env import PushRecoveryEnv

    gpu = jax.default_backend() != "cpu"
    sizes = args.sizes or ([4096, 16384, 65536] if gpu else [256])
    repeats = args.repeats or (2 if gpu else 1)
    preset_episodes = (100 if gpu else 0) if args.preset_episodes is None \
        else args.preset_episodes
    cfg = args.cfg
    robot = args.loaded_robot      # cfg.robot at cfg.sim.dt_s (parse_args)
    t0 = time.perf_counter()
    env = PushRecoveryEnv(cfg, robot)
    env_s = time.perf_counter() - t0
    n_steps = env.n_ticks * env.substeps
    report = {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
              "jax": jax.__version__, "host_cores": os.cpu_count(),
              "robot": cfg.robot, "physics_steps_per_trial": n_steps, "dt_s": cfg.sim.dt_s,
              "env_build_s": round(env_s, 2), "overrides": args.set, "rows": [],
              "compile_s": {}}
    for n in sizes:
        row = {"size": n}
        if "bare" not in args.skip:
            c, sps = bare_physics(robot, n, n_steps, repeats)
            row.update(bare_steps_per_s=round(sps), bare_compile_s=round(c, 2))
        if "trial" not in args.skip:
            c, sps, tps = push_trials(env, n, repeats)
            row.update(trial_steps_per_s=round(sps), trials_per_s=round(tps, 1),
                       trial_compile_s=round(c, 2))
        if args.ppo_env:
            c, sps = ppo_env(env, n, repeats)
            row.update(ppo_env_steps_per_s=round(sps), ppo_env_compile_s=round(c, 2))
        if "bare_steps_per_s" in row and "trial_steps_per_s" in row:
            row["overhead"] = round(1 - row["trial_steps_per_s"] / row["bare_steps_per_s"], 3)
        report["rows"].append(row)
        _progress(args, f"size {n}: {row}")
    if "trial" not in args.skip:
        report["compile_s"]["trial"] = report["rows"][0]["trial_compile_s"]
    if "cpu" not in args.skip:
        worlds = args.cpu_worlds or 64 * (os.cpu_count() or 1)
        sps, nthread = cpu_peer(robot, worlds, n_steps)
        report.update(cpu_rollout_steps_per_s=round(sps), cpu_rollout_threads=nthread,
                      cpu_rollout_worlds=worlds)
        _progress(args, f"MuJoCo C rollout: {sps:,.0f} steps/s on {nthread} threads")
    if "train_step" not in args.skip:
        gcfg = train.preset_config("gpu", args.set)
        if not gpu:   # the preset's table and optimiser at the smallest size's trials
            c = min(gcfg.es.candidates, sizes[0] // 2)
            gcfg = train.preset_config("gpu", args.set + [
                f"es.candidates={c}", f"es.trials={c * max(1, sizes[0] // c)}"])
        c, warm, trials = train_step_compile(gcfg, _robot_for(gcfg, robot))
        report["compile_s"]["train_step"] = round(c, 2)
        report["train_step"] = {"trials_per_episode": trials, "episode_s": round(warm, 3)}
        _progress(args, f"train_step: compile {c:.1f} s, episode {warm:.2f} s, {trials} trials")
    if preset_episodes:
        import tempfile
        gcfg = train.preset_config("gpu", args.set + [f"train.episodes={preset_episodes}"])
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run = train.train(gcfg, tmp, progress=False, robot=_robot_for(gcfg, robot))
            wall = time.perf_counter() - t0
        import numpy as np
        walls = np.array([r["wall_s"] for r in run.rows])
        report["preset"] = {"name": "gpu", "episodes": preset_episodes,
                            "trials_per_episode": run.trainer.trials_per_episode,
                            "wall_s": round(wall, 2),
                            "build_s": round(float(walls[0] - run.compile_s), 2),
                            "first_episode_s": round(run.compile_s, 2),
                            "episode_s": round(float(np.median(np.diff(walls))), 3)
                            if len(walls) > 1 else None}
        _progress(args, f"gpu preset: {preset_episodes} episodes in {wall:.1f} s")
    report["peak_device_bytes"] = peak_device_bytes()
    report["peak_host_rss_bytes"] = peak_host_rss_bytes()
    if args.json:
        print(jsonout.dumps(report))
    else:
        print_table(report)
    return 0


def _robot_for(cfg, robot):
    """`robot`, or the same model at `cfg`'s time step (the `gpu` preset runs at 0.004 s
    where the physics rows run at `--set sim.dt_s`, 0.002 s by default)."""
    from pushrec_jax.sim import robot as robot_lib

    if abs(robot.model.opt.timestep - cfg.sim.dt_s) < 1e-12:
        return robot
    return robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s, leg_contacts=cfg.sim.leg_contacts)


def _progress(args, line):
    print(line, file=sys.stderr if args.json else sys.stdout, flush=True)


def print_table(r):
    print(f"\n{r['device']} ({r['backend']}, JAX {r['jax']}), dt {r['dt_s']} s, "
          f"{r['physics_steps_per_trial']} physics steps per trial")
    print(f"{'worlds':>8} {'bare steps/s':>14} {'trial steps/s':>14} {'trials/s':>10} "
          f"{'overhead':>9}")
    for row in r["rows"]:
        print(f"{row['size']:>8} {row.get('bare_steps_per_s', float('nan')):>14,.0f} "
              f"{row.get('trial_steps_per_s', float('nan')):>14,.0f} "
              f"{row.get('trials_per_s', float('nan')):>10,.1f} "
              f"{row.get('overhead', float('nan')):>9.1%}")
    for row in r["rows"]:
        if "ppo_env_steps_per_s" in row:
            print(f"{row['size']:>8} worlds: PPO training env {row['ppo_env_steps_per_s']:,.0f} "
                  f"physics steps/s")
    if "cpu_rollout_steps_per_s" in r:
        print(f"MuJoCo C rollout, {r['cpu_rollout_threads']} threads: "
              f"{r['cpu_rollout_steps_per_s']:,.0f} steps/s")
    dev = r["peak_device_bytes"]
    print(f"compile (s): {r['compile_s']}; peak memory: device "
          f"{'n/a' if dev is None else f'{dev / 2**30:.2f} GiB'}, host "
          f"{r['peak_host_rss_bytes'] / 2**30:.2f} GiB")
    if "preset" in r:
        print(f"gpu preset: {r['preset']}")


if __name__ == "__main__":
    sys.exit(main())
