"""Where a run's compile time went: a report of a `PUSHREC_COMPILE_LOG` file.

    PUSHREC_COMPILE_LOG=/tmp/compile.log make test
    python experiments/perf/compile_report.py /tmp/compile.log [--top 25]

Per test (or `-` outside pytest): XLA compile seconds and programs, trace and lowering
seconds, seconds the persistent cache saved; then every function one process lowered more
than once (a second program of the same function: a second compile, unless the persistent
cache had it). The log's lines come from `pushrec_jax.jaxsetup.log_compiles`.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

BACKEND = "/jax/core/compile/backend_compile_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
TRACE = "/jax/core/compile/jaxpr_trace_duration"
SAVED = "/jax/compilation_cache/compile_time_saved_sec"


def read(path: Path) -> list[tuple[int, str, str, float, str]]:
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split("\t")
        if len(parts) != 6:
            raise ValueError(f"{path}:{n}: not a compile-log line (6 tab-separated fields)")
        _, pid, test, event, secs, fun = parts
        rows.append((int(pid), test.split(" ")[0], event, float(secs), fun))
    return rows


def report(rows, top: int = 25) -> str:
    per = collections.defaultdict(lambda: [0.0, 0, 0.0, 0.0])
    lowered = collections.Counter()
    for pid, test, event, secs, fun in rows:
        p = per[test]
        if event == BACKEND:
            p[0] += secs
            p[1] += 1
        elif event in (TRACE, LOWER):
            p[2] += secs
        elif event == SAVED:
            p[3] += secs
        if event == LOWER:
            lowered[(pid, test, fun)] += 1
    lines = [f"{'compile s':>9} {'n':>3} {'trace+lower s':>13} {'saved s':>8}  test"]
    for test, (b, n, t, s) in sorted(per.items(), key=lambda kv: -kv[1][0])[:top]:
        lines.append(f"{b:9.1f} {n:3d} {t:13.1f} {s:8.1f}  {test}")
    tot = [sum(p[i] for p in per.values()) for i in range(4)]
    lines.append(f"{tot[0]:9.1f} {int(tot[1]):3d} {tot[2]:13.1f} {tot[3]:8.1f}  (all)")
    again = [(k, c) for k, c in lowered.items() if c > 1]
    lines.append("")
    lines.append("lowered more than once in one process:" if again else
                 "no function lowered twice in one process")
    for (pid, test, fun), c in sorted(again, key=lambda kc: -kc[1]):
        lines.append(f"  {c} x {fun}  ({test}, pid {pid})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args(argv)
    if not args.log.is_file():
        print(f"compile_report: no such log {args.log}", file=sys.stderr)
        return 2
    try:
        rows = read(args.log)
    except ValueError as e:
        print(f"compile_report: {e}", file=sys.stderr)
        return 2
    print(report(rows, args.top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
