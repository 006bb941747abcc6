"""Episodes split over devices give the same training as one device (4 CPU devices here),
to float rounding: XLA compiles the trials' per-device loop of the 1- and 4-device programs
apart, and some trials round differently in their last bits (docs/ARCHITECTURE.md)."""

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent("""
    import pushrec_jax
    from pushrec_jax.jaxsetup import enable_compilation_cache
    enable_compilation_cache()
    import jax, numpy as np
    from pushrec_jax.learn import train
    assert jax.device_count() == 4, jax.devices()
    # 6 candidates + the mean x 2 pushes = 14 trials: not a multiple of 4 (padding runs).
    # train.shards=8 on both: the same chunks of trials, looped over on every device
    # (8 on one, 2 on each of four), whatever the device count.
    cfg = train.preset_config("quick", ["env.walk=stop", 'es.learn=["ankle","hip","step"]',
                                        "es.candidates=6", "es.trials=12", "env.trial_s=0.6",
                                        "push.time_s=0.2", "train.shards=8"])
    out = {}
    for n in (1, 4):
        tr = train.Trainer(cfg, devices=jax.devices()[:n])
        state = tr.init()
        fits = []
        for ep in range(2):
            state, m = tr.train_step(state, tr.hyper, train.episode_key(0, ep))
            fits.append(float(m.fitness_mean))
        # Any tables x pushes through the same program (Trainer.evaluate: no compile).
        tabs = jax.tree.map(lambda *x: jax.numpy.stack(x), tr.table(state), tr.table(tr.init()))
        ev = tr.evaluate(tabs, jax.tree.map(lambda x: x[:5], tr.validation_pushes(0)))
        assert tr.compilations() == 3
        out[n] = (np.asarray(state.mean), fits, tr.mesh.devices.size, ev)
    assert out[1][2] == 1 and out[4][2] == 4
    assert out[4][3].fitness.shape == (2, 5)
    np.testing.assert_allclose(out[1][3].fitness, out[4][3].fitness, rtol=1e-4, atol=1e-4)
    # Measured: at most 5.1e-7 apart in the table (7e-6 relative) after 2 episodes.
    np.testing.assert_allclose(out[1][0], out[4][0], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(out[1][1], out[4][1], rtol=1e-4, atol=1e-4)
    assert np.any(out[4][0] != np.asarray(tr.x0)), "the table did not move"
    print("SAME", out[4][1], float(np.max(np.abs(out[1][0] - out[4][0]))))
""")


def test_four_devices_train_like_one():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=4").strip()
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                       env=env, timeout=1200)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    assert "SAME" in r.stdout
