"""Brax PPO on the push env: a few iterations move the policy; the MLP export round-trips;
the NumPy runtime's MLP matches JAX; an MLP that outputs zero is the bare walk."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import programs_of

from pushrec_jax import config as config_lib
from pushrec_jax.control import mlp, policy
from pushrec_jax.deploy import export, runtime
from pushrec_jax.task import trial
from pushrec_jax.task.env import OBS_SIZE, PushRecoveryEnv

ROOT = Path(__file__).resolve().parent.parent
# One worker takes the whole module (pytest-xdist --dist loadgroup), so its module-scoped
# run is computed once, not once per worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_ppo')]

# Brax's own initial exploration noise (ppo.BRAX_INIT_STD, without importing Brax here).
BRAX_INIT_STD = float(np.log(2.0) + 0.001)
TINY = config_lib.PPOConfig(
    num_timesteps=480, num_envs=8, batch_size=8, num_minibatches=2, unroll_length=6,
    num_updates_per_batch=2, num_evals=3, num_eval_envs=8, learning_rate=1e-3,
    entropy_cost=1e-3, discounting=0.97, reward_scaling=0.01, hidden=(16, 16), seed=0,
    init_std=BRAX_INIT_STD)


PPO_ENV_SETS = ["push.like_es=true", "env.trial_s=0.4", "push.time_s=0.1",
                "recovery.mlp_deadband=0.25"]


@pytest.fixture(scope="module")
def ppo_env(robot):
    cfg = config_lib.apply_overrides(config_lib.Config(), PPO_ENV_SETS)
    return PushRecoveryEnv(cfg.validate(), robot)


OFFSET = 10_000  # as a restored run's: every step the callbacks see counts on from it


@pytest.fixture(scope="module")
def trained(ppo_env):
    from pushrec_jax.learn import ppo

    evals, saved = [], []
    with programs_of("generate_eval_unroll") as eval_programs:
        learned, make_policy, params = ppo.train_policy(
            ppo_env, TINY, lambda step, m: evals.append(dict(m, step=step)),
            brax_params_fn=lambda step, p: saved.append((step, p)), step_offset=OFFSET)
    # Brax's evaluator ran 3 times through one program (`jaxsetup.brax_evaluator_compat`).
    assert len(eval_programs) == 1, eval_programs
    return learned, make_policy, params, evals, saved


def test_a_few_iterations_change_the_policy_and_its_return(trained):
    learned, make_policy, params, evals, saved = trained
    assert len(evals) == TINY.num_evals
    # Steps count on from the offset; Brax's params are handed over at every evaluation,
    # the last ones being what training returns.
    steps = [e["step"] for e in evals]
    assert steps[0] == OFFSET and steps == sorted(set(steps)) and steps[-1] >= OFFSET + 480
    assert [s for s, _ in saved] == steps
    for a, b in zip(jax.tree.leaves(saved[-1][1]), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    returns = [e["eval/episode_reward"] for e in evals]
    assert all(np.isfinite(returns)) and returns[0] != returns[-1]
    # The deterministic policy the export holds is Brax's own, to float32 rounding.
    obs = jax.random.normal(jax.random.PRNGKey(3), (64, OBS_SIZE)) * 0.5
    brax_a = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))[0]
    ours = jax.vmap(lambda o: mlp.normalised_action(learned, o))(obs)
    assert np.max(np.abs(np.asarray(brax_a) - np.asarray(ours))) <= 1e-5
    assert np.std(np.asarray(ours)) > 0


def test_export_round_trip_and_runtime_mlp_matches_jax(trained, ppo_env, tmp_path, robot):
    learned = trained[0]
    path = export.save(tmp_path / "ppo.npz", ppo_env.cfg, robot, learned)
    ex = export.load(path, robot)
    assert ex.policy_kind == "mlp"
    back = export.mlp_policy(ex)
    for a, b in zip(jax.tree.leaves(learned), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    net = runtime.MLP(ex.mlp)
    obs = np.random.default_rng(0).normal(size=(200, OBS_SIZE)) * 0.5
    jax_a = np.asarray(jax.vmap(lambda o: mlp.normalised_action(back, o))(
        jnp.asarray(obs, jnp.float32)))
    np_a = np.stack([net(o) for o in obs.astype(np.float32)])
    assert np.max(np.abs(jax_a - np_a)) <= 1e-5
    # The controller turns it into A as the env does: θ_target and x_capture through the
    # trigger deadband, then the recovery limits (`env.scale_action`).
    # The learned net and a louder copy (last layer x 20), so that actions fall on both
    # sides of the deadband.
    from pushrec_jax.task.env import scale_action
    loud = back._replace(weights=tuple(back.weights[:-1]) + (back.weights[-1] * 20.0,),
                         biases=tuple(back.biases[:-1]) + (back.biases[-1] * 20.0,))
    rng = np.random.default_rng(1)
    zeroed = passed = 0
    for k, net_k in enumerate((back, loud)):
        ctl = runtime.Controller(export.load(
            export.save(tmp_path / f"net{k}.npz", ppo_env.cfg, robot, net_k), robot))
        assert ctl.mlp_deadband == 0.25
        for _ in range(64):
            theta = rng.normal(size=(3, 2)) * 0.5
            ws, ps_hip = int(rng.integers(4)), rng.integers(2, size=2)
            ps_step = bool(rng.integers(2))
            got = np.stack(ctl.act(theta[0], theta[1], theta[2], ws, ps_hip, ps_step))
            o = np.concatenate([theta.reshape(6), np.eye(4)[ws], ps_hip, [float(ps_step)]])
            a = mlp.normalised_action(net_k, jnp.asarray(o, jnp.float32))
            want = np.stack(scale_action(ppo_env.cfg, a))
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
            zeroed += int(np.sum(got[1:] == 0.0))
            passed += int(np.sum(got[1:] != 0.0))
    assert zeroed > 0 and passed > 0, (zeroed, passed)
    # Scoring an export uses the deadband it was trained with (compare.py, push_demo.py),
    # on the same start states.
    from pushrec_jax.eval import evaluate
    assert evaluate.mlp_deadband(str(path)) == 0.25
    assert evaluate.mlp_deadband("default") is None
    other = ppo_env.with_mlp_deadband(0.1)
    assert other.cfg.recovery.mlp_deadband == 0.1 and ppo_env.cfg.recovery.mlp_deadband == 0.25
    assert other._starts is ppo_env._starts


# The final region of a PPO run on the time-limit test's config (`ppo.run`): none and
# default through one program, the learned MLP through another.
REGION_SETS = PPO_ENV_SETS + ["train.region_magnitudes=2", "train.region_max_ns=0.5"]


def test_zero_output_mlp_is_the_bare_walk(robot):
    """An MLP whose last layer is zero acts A = 0: over the grid of a run's final region
    every trial is the zero table's, to float rounding. The programs are those `ppo.run`
    scores its region with on the time-limit test's config (TINY's hidden layers), so that
    run, in a process of its own, loads them from JAX's persistent cache instead of
    compiling them."""
    from pushrec_jax.learn import runs

    cfg = config_lib.apply_overrides(config_lib.Config(), REGION_SETS).validate()
    env = PushRecoveryEnv(cfg, robot)
    grid = runs.region_grid(cfg, env)
    widths = (OBS_SIZE,) + TINY.hidden + (12,)
    key = jax.random.PRNGKey(1)
    w = tuple(jax.random.normal(jax.random.fold_in(key, i), (a, b)) * (i < len(widths) - 2)
              for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])))
    b = tuple(jnp.full(n, 0.3, jnp.float32) * (i < len(widths) - 2)
              for i, n in enumerate(widths[1:]))
    assert np.all(np.asarray(w[-1]) == 0) and np.any(np.asarray(w[0]) != 0)
    net = mlp.MLPPolicy(jnp.zeros(OBS_SIZE), jnp.ones(OBS_SIZE), w, b)
    tables = jax.tree.map(lambda *x: jnp.stack(x), policy.zeros(cfg.table),
                          policy.default_table(cfg.table))
    none, default = trial.stability_region(env, tables, grid)
    learned = trial.stability_region(env, jax.tree.map(lambda x: x[None], net), grid)[0]
    # Two programs of other batch sizes: XLA rounds their last bits apart (about 2e-6 here).
    np.testing.assert_allclose(np.asarray(learned.fitness), np.asarray(none.fitness),
                               rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(learned.survived), np.asarray(none.survived))
    assert np.all(np.isfinite(np.asarray(default.fitness)))
    assert len(np.unique(np.asarray(none.fitness))) > 1      # the pushes differ


def test_mlp_export_with_a_bad_layer_is_refused_naming_it(tmp_path, robot):
    cfg = config_lib.Config()
    net = mlp.MLPPolicy(np.zeros(OBS_SIZE, np.float32), np.ones(OBS_SIZE, np.float32),
                        (np.ones((OBS_SIZE, 4), np.float32), np.ones((4, 12), np.float32)),
                        (np.zeros(4, np.float32), np.zeros(12, np.float32)))
    arrays = export.to_arrays(cfg, robot, net)
    arrays["mlp_w1"] = np.ones((5, 12), np.float32)       # does not follow layer 0's width
    bad = export.write_npz_atomic(tmp_path / "bad.npz", arrays)
    with pytest.raises(export.ExportError, match="mlp_w1"):
        export.load(bad)
    del arrays["mlp_b0"]
    bad = export.write_npz_atomic(tmp_path / "bad2.npz", arrays)
    with pytest.raises(export.ExportError, match="mlp_b0"):
        export.load(bad)


@pytest.mark.parametrize("args, words", [
    (["--preset", "big"], "unknown preset"),
    (["--set", "ppo.num_envs=3"], "multiple of ppo.num_envs"),
    (["--set", "ppo.nope=1"], "unknown PPO setting"),
    (["--set", "es.sigma=x"], "es.sigma"),
    (["--set", "ppo.init_std=0"], "ppo.init_std"),
    (["--time-limit", "0"], "--time-limit"),
])
def test_cli_bad_input_exits_2_with_one_line(args, words, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "train_ppo.py"), *args,
                        "--out", str(tmp_path / "run")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.startswith("train_ppo:")]
    assert len(lines) == 1 and words in lines[0], r.stderr


def test_restore_starts_from_the_saved_params(trained, ppo_env, tmp_path):
    """Saved Brax params load back (atomically written, with their step); a run restored from
    them starts from exactly those params (Brax's num_timesteps=0: no training compiled)."""
    from pushrec_jax.learn import ppo

    learned, _, params, evals, saved = trained
    step = saved[-1][0]
    ppo.save_brax_params(tmp_path / ppo.BRAX_PARAMS, step, params, TINY.hidden)
    assert not list(tmp_path.glob(".*.tmp"))
    rows = [{"step": e["step"], "wall_s": 1.0 + i} for i, e in enumerate(evals)]
    (tmp_path / "metrics.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in rows)
        + '{"step": 99999999, "wall_s": 9}\n{"step": 1')        # a later row, a cut line
    whole = dataclasses.replace(TINY, num_timesteps=step + 960)

    def cfg_of(c, base=ppo_env.cfg):
        return dataclasses.replace(base, ppo=c)

    r = ppo.load_restore(tmp_path, cfg_of(whole))
    assert r.step == step and r.rows == rows and r.wall_s == rows[-1]["wall_s"]
    this = ppo.continued(whole, r)
    assert this.num_timesteps == 960 and this.seed != TINY.seed
    assert 2 <= this.num_evals <= TINY.num_evals
    assert ppo.continued(whole, None) is whole
    back, _, got = ppo.train_policy(ppo_env, dataclasses.replace(TINY, num_timesteps=0),
                                    restore_params=r.params)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(learned)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(config_lib.ConfigError, match="hidden"):
        ppo.load_restore(tmp_path, cfg_of(dataclasses.replace(whole, hidden=(8, 8))))
    with pytest.raises(config_lib.ConfigError, match="leaves none"):
        ppo.load_restore(tmp_path, cfg_of(dataclasses.replace(whole, num_timesteps=step)))
    # A run trained without the trigger deadband (config.json written before it existed)
    # is not continued under one: the same network would act differently.
    meta = {"config": json.loads(config_lib.to_json(ppo_env.cfg))}
    del meta["config"]["recovery"]["mlp_deadband"]
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(config_lib.ConfigError, match="mlp_deadband=0.0"):
        ppo.load_restore(tmp_path, cfg_of(whole))
    off = config_lib.apply_overrides(ppo_env.cfg, ["recovery.mlp_deadband=0"])
    assert ppo.load_restore(tmp_path, cfg_of(whole, off)).step == step


def test_training_state_is_placed_on_brax_pmap_mesh():
    """jaxsetup's `device_put_replicated` puts the training state on a mesh named like
    Brax's pmap axis, so Brax's epoch and evaluator see one sharding from call to call (no
    recompiles)."""
    from brax.training.agents.ppo import train as ppo_train

    from pushrec_jax import jaxsetup

    assert jaxsetup.BRAX_PMAP_AXIS == ppo_train._PMAP_AXIS_NAME
    jaxsetup.brax_pmap_compat()
    x = jax.device_put_replicated({"a": jnp.ones(3)}, jax.local_devices()[:1])["a"]
    assert x.shape == (1, 3)
    if jaxsetup.brax_pmap_compat.__module__ == getattr(jax.device_put_replicated,
                                                        "__module__", None):
        assert x.sharding.mesh.axis_names == (jaxsetup.BRAX_PMAP_AXIS,)


@pytest.mark.parametrize("make, words", [
    (lambda d: d / "missing", "no such run folder"),
    (lambda d: d, "no brax_params.pkl"),
])
def test_cli_restore_bad_input_exits_2_with_one_line(make, words, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "train_ppo.py"),
                        "--restore", str(make(tmp_path)), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.startswith("train_ppo:")]
    assert len(lines) == 1 and words in lines[0], r.stderr
    assert not (tmp_path / "run").exists()    # nothing written before the check


def test_trigger_deadband_leaves_hip_and_step_off_near_zero():
    """θ_target and x_capture are 0 below the deadband and reach the full range at 1;
    p_aux passes untouched; a deadband outside [0, 1) is refused at config time."""
    from pushrec_jax.task.env import trigger_deadband

    a = jnp.array([[0.1, -0.9], [0.2, -0.25], [0.6, -1.0]], jnp.float32)
    out = np.asarray(trigger_deadband(a, 0.25))
    np.testing.assert_array_equal(out[0], np.asarray(a[0]))
    np.testing.assert_allclose(out[1:], [[0.0, 0.0], [0.35 / 0.75, -1.0]], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(trigger_deadband(a, 0.0)), np.asarray(a))
    for bad in ("1.0", "-0.1"):
        with pytest.raises(config_lib.ConfigError, match="mlp_deadband"):
            config_lib.apply_overrides(config_lib.Config(),
                                       [f"recovery.mlp_deadband={bad}"]).validate()


def test_exploration_noise_starts_at_init_std():
    """The policy's tanh-normal noise starts at `init_std` (pre-tanh), not Brax's 0.69;
    its mean, the exported deterministic policy, is the network's own."""
    import functools

    from brax.training.agents.ppo import networks as ppo_networks

    from pushrec_jax.learn import ppo

    make = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(8,),
                             value_hidden_layer_sizes=(8,))
    stds = []
    for init_std in (ppo.BRAX_INIT_STD, 0.1):
        nets = ppo._networks_with_std(make, init_std, OBS_SIZE, 6)
        params = nets.policy_network.init(jax.random.PRNGKey(0))
        logits = nets.policy_network.apply(None, params, jnp.zeros((1, OBS_SIZE)))
        dist = nets.parametric_action_distribution.create_dist(logits)
        loc = jnp.split(logits, 2, axis=-1)[0]
        np.testing.assert_array_equal(np.asarray(dist.loc), np.asarray(loc))
        stds.append(np.asarray(dist.scale))
    # The same network: only the scale differs, by the ratio asked for.
    np.testing.assert_allclose(stds[1], stds[0] * 0.1 / ppo.BRAX_INIT_STD, rtol=1e-6)
    assert np.all(np.abs(stds[1] - 0.1) < 0.02), stds[1]


# The time-limit run, in a process of its own: Brax's programs traced a second time in one
# process come out as different HLO (JAX's tracing caches still hold part of the first
# trace), so they miss the persistent cache and compile again (about 140 s here). A fresh
# process traces them as the `trained` fixture did, with TINY's settings, and loads them.
TIME_LIMIT_RUN = """
import sys
import pushrec_jax
from pushrec_jax.jaxsetup import enable_compilation_cache
enable_compilation_cache()
import dataclasses
import json
from pushrec_jax import config as config_lib
from pushrec_jax.learn import ppo
cfg = config_lib.apply_overrides(config_lib.Config(), json.loads(sys.argv[1]))
cfg = dataclasses.replace(cfg, ppo=config_lib.from_dict(config_lib.PPOConfig,
                                                        json.loads(sys.argv[2]))).validate()
s = ppo.run(cfg, sys.argv[3], progress=False, figure=False, time_limit_s=1e-3)
print("SUMMARY", json.dumps(s))
"""


def test_time_limit_stops_at_an_evaluation_with_its_params(ppo_env, tmp_path):
    """`run(time_limit_s=...)` ends training at the first evaluation after step 0, finishes
    the folder from that evaluation's params (export = saved Brax params), and says so."""
    import pickle

    from pushrec_jax.learn import ppo

    sets = REGION_SETS      # its region programs: test_zero_output_mlp_is_the_bare_walk's
    c = TINY     # evaluations at steps 0, 240 and 480: it stops at 240
    cfg = dataclasses.replace(config_lib.apply_overrides(config_lib.Config(), sets),
                              ppo=c).validate()
    r = subprocess.run([sys.executable, "-c", TIME_LIMIT_RUN, json.dumps(sets),
                        json.dumps(config_lib.to_dict(c)), str(tmp_path)],
                       capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    s = json.loads(r.stdout.split("SUMMARY ", 1)[1])
    rows = [json.loads(ln) for ln in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert s["stopped_early"] is True and len(rows) == 2 and rows[0]["step"] == 0
    assert s["env_steps"] == rows[1]["step"] < c.num_timesteps
    with open(tmp_path / ppo.BRAX_PARAMS, "rb") as f:
        blob = pickle.load(f)
    assert blob["step"] == rows[1]["step"]
    ex = export.mlp_policy(export.load(tmp_path / "params.npz", ppo_env.robot))
    want = mlp.from_brax(blob["params"][0], blob["params"][1])
    for a, b in zip(jax.tree.leaves(ex), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    snaps = sorted(p.name for p in (tmp_path / "snapshots").glob("*.npz"))
    assert snaps == [f"step_{r['step']:010d}.npz" for r in rows]
    # What is left of the budget is a restore away.
    assert ppo.load_restore(tmp_path, cfg).step == rows[1]["step"]
