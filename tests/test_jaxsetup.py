"""The compile log ($PUSHREC_COMPILE_LOG): one line per compile step, summed up per test by
experiments/perf/compile_report.py. No MJX."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from pushrec_jax import jaxsetup

ROOT = Path(__file__).resolve().parent.parent


def test_compile_log_names_the_test_and_the_program(tmp_path):
    log = tmp_path / "compile.log"
    stop = jaxsetup.log_compiles(log, min_s=0.0)
    try:
        def a_program_of_our_own(x):
            return jnp.sin(x) * 3.0 + 1.0

        f = jax.jit(a_program_of_our_own)
        f(jnp.arange(7.0)).block_until_ready()
        f(jnp.arange(7.0)).block_until_ready()          # no second program
        f(jnp.arange(9.0)).block_until_ready()          # another shape: another program
    finally:
        stop()
    jax.jit(lambda x: x - 1)(jnp.ones(5))                # after stop(): not logged
    lines = [ln.split("\t") for ln in log.read_text().splitlines()]
    assert lines and all(len(p) == 6 for p in lines)
    ours = [p for p in lines if p[5] == "jit(a_program_of_our_own)"]
    events = [p[3] for p in ours]
    assert events.count("/jax/core/compile/jaxpr_to_mlir_module_duration") == 2
    assert all("test_compile_log_names_the_test_and_the_program" in p[2] for p in ours)
    assert not any("lambda" in p[5] for p in lines)

    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "perf" / "compile_report.py"),
                        str(log)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "test_compile_log_names_the_test_and_the_program" in r.stdout
    assert "2 x jit(a_program_of_our_own)" in r.stdout


def test_compile_report_refuses_what_is_not_a_log(tmp_path):
    bad = tmp_path / "x.log"
    bad.write_text("not\ta log line\n")
    for path in (bad, tmp_path / "missing.log"):
        r = subprocess.run([sys.executable, str(ROOT / "experiments" / "perf" / "compile_report.py"),
                            str(path)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith("compile_report:")


def test_compile_log_threshold_from_the_environment(monkeypatch):
    monkeypatch.delenv(jaxsetup.COMPILE_LOG_MIN_ENV, raising=False)
    assert jaxsetup._compile_log_min_s() == 0.5
    monkeypatch.setenv(jaxsetup.COMPILE_LOG_MIN_ENV, "0")
    assert jaxsetup._compile_log_min_s() == 0.0
    for bad in ("fast", "-1", "nan"):
        monkeypatch.setenv(jaxsetup.COMPILE_LOG_MIN_ENV, bad)
        with pytest.raises(ValueError, match=rf"\$PUSHREC_COMPILE_LOG_MIN_S .* got '{bad}'"):
            jaxsetup._compile_log_min_s()


@pytest.mark.parametrize("before, after", [
    ("", jaxsetup.GPU_DETERMINISM_FLAG),
    ("--xla_cpu_multi_thread_eigen=false",
     f"--xla_cpu_multi_thread_eigen=false {jaxsetup.GPU_DETERMINISM_FLAG}"),
    ("--xla_gpu_deterministic_ops=false", "--xla_gpu_deterministic_ops=false"),  # the user's
])
def test_deterministic_gpu_ops_adds_the_flag_unless_given(monkeypatch, before, after):
    monkeypatch.setenv("XLA_FLAGS", before)
    jaxsetup.deterministic_gpu_ops()
    assert os.environ["XLA_FLAGS"] == after
