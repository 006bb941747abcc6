"""One table for standing and walking: merge a standing run's STOP cells into a walking run.

    python experiments/train_es.py --preset gpu --out runs/gpu                          # standing
    python experiments/train_es.py --preset gpu --set env.walk=forward --out runs/gpu_walking
    python experiments/merge_tables.py --standing runs/gpu/params.npz \\
        --walking runs/gpu_walking/params.npz --out runs/merged/params.npz
    python experiments/stability_region.py --params runs/merged/params.npz --walk stop --json

A table with the walk state WS among its inputs (`table.use_ws`, the `gpu` preset's table)
has separate cells for standing still (WS = STOP). A run pushed only while walking never
visits them, a run pushed standing trains them: the merged export is the walking one with
its STOP cells from the standing one (`policy.with_stop_cells`). Both exports must be tables
of one discretisation for one robot, walk, recovery and sensor model; the output is written
atomically. Bad input: one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pushrec_jax import jsonout


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--standing", required=True, metavar="PATH.npz",
                   help="export of a run pushed standing (env.walk=stop)")
    p.add_argument("--walking", required=True, metavar="PATH.npz",
                   help="export of a run pushed walking (env.walk=inplace or forward)")
    p.add_argument("--out", required=True, metavar="PATH.npz")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.deploy import export

    out = Path(args.out)
    if out.suffix != ".npz":
        p.exit(2, f"merge_tables: --out {out}: must end in .npz\n")
    for flag, path in (("--standing", args.standing), ("--walking", args.walking)):
        if not Path(path).is_file():   # before --out's folder is made: a refusal leaves nothing
            p.exit(2, f"merge_tables: {flag} {path}: no such file\n")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        p.exit(2, f"merge_tables: --out {out}: cannot create its folder ({err.strerror})\n")
    try:
        path = export.merge_stop_cells(args.standing, args.walking, out)
    except export.ExportError as err:
        p.exit(2, f"merge_tables: {err}\n")
    except OSError as err:
        p.exit(2, f"merge_tables: --out {out}: cannot be written ({err.strerror})\n")
    report = {"standing": args.standing, "walking": args.walking, "out": str(path)}
    print(jsonout.dumps(report) if args.json else f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
