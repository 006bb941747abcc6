"""Start N processes of one distributed run on this machine (for testing the multi-process path).

    python experiments/launch_local.py 2 -- --preset quick --out runs/quick_2p
    python experiments/launch_local.py 2 --devices-per-process 2 -- --preset quick --episodes 4
    python experiments/launch_local.py 2 --gpu-each -- --preset gpu --out runs/gpu_2p

Runs `experiments/train_es.py ARGS --distributed --coordinator 127.0.0.1:PORT
--num-processes N --process-id I` for I = 0 .. N-1 (a free PORT unless --port), each with
JAX's CPU collectives through gloo. `--devices-per-process K` gives each process K CPU
devices (XLA's host platform device count); `--gpu-each` gives process I the GPU I
(CUDA_VISIBLE_DEVICES=I). Process 0's output passes through; the others' stderr lines are
prefixed with [pI]. When a process exits with an error, the others get
`--distributed-timeout` seconds (train_es's, 120 by default) to stop on their own, then are
killed. The exit code is process 0's, or the first failing process's when 0 succeeded.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRAIN_ES = ROOT / "experiments" / "train_es.py"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def commands(n: int, args: list[str], port: int) -> list[list[str]]:
    """The N command lines: train_es.py with ARGS and each process's place."""
    return [[sys.executable, str(TRAIN_ES), *args, "--distributed", "--coordinator",
             f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)]
            for i in range(n)]


def environments(n: int, devices_per_process: int | None, gpu_each: bool,
                 base=os.environ) -> list[dict]:
    out = []
    for i in range(n):
        env = dict(base)
        if devices_per_process is not None:
            flags = env.get("XLA_FLAGS", "")
            env["XLA_FLAGS"] = (f"{flags} --xla_force_host_platform_device_count="
                                f"{devices_per_process}").strip()
        if gpu_each:
            env["CUDA_VISIBLE_DEVICES"] = str(i)
        out.append(env)
    return out


def _relay(stream, prefix: str, sink) -> None:
    for line in iter(stream.readline, ""):
        sink.write(prefix + line)
        sink.flush()


def timeout_of(args: list[str]) -> int:
    """train_es's --distributed-timeout among ARGS (its default, 120, when absent)."""
    for i, a in enumerate(args):
        if a == "--distributed-timeout" and i + 1 < len(args):
            return int(args[i + 1])
        if a.startswith("--distributed-timeout="):
            return int(a.split("=", 1)[1])
    return 120


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv:
        print("launch_local: usage: launch_local.py N [options] -- TRAIN_ES_ARGS",
              file=sys.stderr)
        return 2
    cut = argv.index("--")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("processes", type=int)
    p.add_argument("--devices-per-process", type=int, default=None, metavar="K")
    p.add_argument("--gpu-each", action="store_true")
    p.add_argument("--port", type=int, default=None)
    opts = p.parse_args(argv[:cut])
    args = argv[cut + 1:]
    if opts.processes < 1:
        p.exit(2, f"launch_local: N must be >= 1, got {opts.processes}\n")
    if opts.devices_per_process is not None and opts.devices_per_process < 1:
        p.exit(2, f"launch_local: --devices-per-process must be >= 1, got "
                  f"{opts.devices_per_process}\n")
    try:
        grace = timeout_of(args)
    except ValueError:
        p.exit(2, "launch_local: --distributed-timeout must be an integer\n")
    port = opts.port or free_port()
    procs, relays = [], []
    for i, (cmd, env) in enumerate(zip(commands(opts.processes, args, port),
                                       environments(opts.processes, opts.devices_per_process,
                                                    opts.gpu_each))):
        proc = subprocess.Popen(cmd, env=env, cwd=ROOT, text=True,
                                stderr=None if i == 0 else subprocess.PIPE,
                                stdout=None if i == 0 else subprocess.DEVNULL)
        procs.append(proc)
        if i:
            t = threading.Thread(target=_relay, args=(proc.stderr, f"[p{i}] ", sys.stderr),
                                 daemon=True)
            t.start()
            relays.append(t)
    failed_at = None
    try:
        while any(q.poll() is None for q in procs):
            if failed_at is None and any(q.poll() not in (None, 0) for q in procs):
                failed_at = time.monotonic()
            if failed_at is not None and time.monotonic() - failed_at > grace + 10:
                for q in procs:
                    if q.poll() is None:
                        q.kill()
            time.sleep(0.2)
    except KeyboardInterrupt:
        for q in procs:
            q.kill()
        raise
    for t in relays:
        t.join(timeout=5)
    codes = [q.returncode for q in procs]
    if codes[0] != 0:
        return codes[0] if codes[0] > 0 else 1
    bad = [c for c in codes if c != 0]
    return (bad[0] if bad[0] > 0 else 1) if bad else 0


if __name__ == "__main__":
    sys.exit(main())
