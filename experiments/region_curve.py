"""Time to quality: the validated region of runs against their wall seconds, one figure.

    python experiments/region_curve.py runs/robot_s0 runs/robot_s1 --out curve.png
    python experiments/region_curve.py runs/robot --target 8.85,6.49 --out curve.png

Each RUN is a run folder of a `train.validation=region` run (the `robot` preset): its
metrics.jsonl rows carry the region at each checkpoint, standing and walking
(`validation_stand_ns2`, `validation_walk_ns2`), and the wall seconds since the run started
(compile included). `--label` names the runs in the legend (default: the folder names);
`--target STOP,FORWARD` draws the regions to beat. The figure is written atomically. Bad
input (a folder without such rows, a bad target): one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folders")
    p.add_argument("--label", action="append", default=None,
                   help="a legend name per RUN, in order (repeatable)")
    p.add_argument("--target", default=None, metavar="STOP,FORWARD",
                   help="regions to beat, N^2 s^2, drawn dashed")
    p.add_argument("--title", default="")
    p.add_argument("--out", required=True, metavar="PATH.png")
    args = p.parse_args(argv)

    from pushrec_jax.learn import runs as runs_lib

    labels = args.label or [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        p.exit(2, f"region_curve: {len(labels)} --label for {len(args.runs)} runs\n")
    curves = {}
    for label, run in zip(labels, args.runs):
        rows = [r for r in runs_lib.read_metrics(run)
                if r.get("validation_stand_ns2") is not None]
        if not rows:
            p.exit(2, f"region_curve: {run} has no metrics.jsonl rows with a region "
                      f"validation (train.validation=region)\n")
        curves[label] = rows
    targets = None
    if args.target is not None:
        try:
            stop, forward = (float(x) for x in args.target.split(","))
        except ValueError:
            stop = forward = float("nan")
        if not (math.isfinite(stop) and math.isfinite(forward)):
            p.exit(2, f"region_curve: --target must be two numbers STOP,FORWARD, got "
                      f"{args.target!r}\n")
        targets = {"stop": stop, "forward": forward}
    out = Path(args.out)
    if not out.parent.is_dir():
        p.exit(2, f"region_curve: {out.parent} is not a folder\n")

    from pushrec_jax.eval import figures
    from pushrec_jax.learn import folder

    folder.replace_atomic(out, lambda tmp: figures.plot_region_against_time(
        curves, tmp, targets, args.title))
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
