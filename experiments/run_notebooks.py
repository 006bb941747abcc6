"""Execute the notebooks at full size and store them with their outputs, as they are
committed (readable on the web, figures included).

    python experiments/run_notebooks.py                       # every notebook, in place
    python experiments/run_notebooks.py 02_stability_region --out /tmp/nb
    python experiments/run_notebooks.py --small --out /tmp/nb # the suite's size, elsewhere

Each notebook runs top to bottom in a kernel of this interpreter (nbclient) with its size
switch, the first code cell's `SMALL`, set to False (`--small`: True). What is kept: text
and PNG outputs (HTML, widget views and their state are dropped), the execution counts,
and in the notebook's metadata `pushrec`: the SHA-256 of its code cells as they ran
(`code_digest`; `tests/test_notebooks.py` fails when a committed notebook's code differs
from what was last executed), the size and the wall seconds. A notebook is written whole
(atomically) only after it ran to the end; one that fails is left as it was and the
command exits 1 naming the cell.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
NOTEBOOKS = ROOT / "notebooks"
KEEP_MIME = ("text/plain", "image/png")
MAX_BYTES = 2_000_000        # a committed notebook's size at most


def code_digest(nb) -> str:
    """SHA-256 of the notebook's code cells (their sources in order), the size switch's
    value left out, so the executed full-size notebook and its code agree."""
    cells = [c.source for c in nb.cells if c.cell_type == "code"]
    if cells:
        lines = cells[0].splitlines()
        cells[0] = "\n".join(lines[1:]) if lines and lines[0].startswith("SMALL =") \
            else cells[0]
    return hashlib.sha256("\n\x1e\n".join(cells).encode()).hexdigest()


def set_small(nb, small: bool) -> None:
    """The first code cell's first line, `SMALL = ...`, set to `small`."""
    cell = next(c for c in nb.cells if c.cell_type == "code")
    lines = cell.source.splitlines()
    if not lines or not lines[0].startswith("SMALL ="):
        raise ValueError("the first code cell must start with the size switch SMALL = ...")
    cell.source = "\n".join([f"SMALL = {small}"] + lines[1:])


def clear(nb) -> None:
    for c in nb.cells:
        if c.cell_type == "code":
            c.outputs, c.execution_count = [], None
            c.metadata.pop("execution", None)


def keep_small(nb) -> None:
    """Only text and PNG outputs; no widget state, no timing metadata."""
    nb.metadata.pop("widgets", None)
    for c in nb.cells:
        c.metadata.pop("execution", None)
        if c.cell_type != "code":
            continue
        kept = []
        for out in c.outputs:
            if out.output_type in ("display_data", "execute_result"):
                out.data = {k: v for k, v in out.data.items() if k in KEEP_MIME}
                out.metadata = {k: v for k, v in out.get("metadata", {}).items()
                                if k in KEEP_MIME}
                if not out.data:
                    continue
            kept.append(out)
        c.outputs = kept


def kernel_dir() -> tuple[str, str]:
    """(JUPYTER_PATH, kernel name): a kernelspec that runs this interpreter."""
    root = Path(tempfile.mkdtemp(prefix="pushrec_kernel"))
    spec = root / "kernels" / "pushrec"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "pushrec_jax", "language": "python"}))
    return str(root), "pushrec"


def run(path: Path, out: Path, small: bool, timeout: float) -> float:
    import nbformat
    from nbclient import NotebookClient

    from pushrec_jax.deploy import export

    nb = nbformat.read(path, as_version=4)
    set_small(nb, small)
    clear(nb)
    t0 = time.perf_counter()
    client = NotebookClient(nb, timeout=timeout, kernel_name=os.environ["PUSHREC_KERNEL"],
                            resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()
    secs = time.perf_counter() - t0
    keep_small(nb)
    nb.metadata["pushrec"] = {"executed_code_sha256": code_digest(nb),
                              "size": "small" if small else "full",
                              "wall_s": round(secs, 1)}
    export.replace_atomic(out, lambda tmp: nbformat.write(nb, tmp))
    return secs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="notebook names (default: all)")
    p.add_argument("--small", action="store_true", help="the suite's size (SMALL = True)")
    p.add_argument("--out", default=None, help="write the executed notebooks here "
                                               "(default: in place)")
    p.add_argument("--timeout", type=float, default=10800,
                   help="seconds per cell (03's sweep cell runs 5,492 s on a 2-core CPU)")
    args = p.parse_args(argv)
    paths = sorted(NOTEBOOKS.glob("*.ipynb"))
    names = {q.stem for q in paths}
    for n in args.names:
        if Path(n).stem not in names:
            p.exit(2, f"run_notebooks: no notebook {n!r} (one of {', '.join(sorted(names))})\n")
    if args.names:
        paths = [q for q in paths if q.stem in {Path(n).stem for n in args.names}]
    out_dir = Path(args.out) if args.out else NOTEBOOKS
    if args.out and not out_dir.is_dir():
        p.exit(2, f"run_notebooks: --out {args.out} is not a folder\n")
    try:
        import nbclient  # noqa: F401  # boundary: the dev extra, checked before any run
    except ImportError:
        p.exit(2, "run_notebooks: needs nbclient and ipykernel (pip install -e '.[dev]')\n")
    os.environ["JUPYTER_PATH"], os.environ["PUSHREC_KERNEL"] = kernel_dir()
    for path in paths:
        try:
            secs = run(path, out_dir / path.name, args.small, args.timeout)
        except Exception as err:   # nbclient's CellExecutionError names the cell
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            print(f"run_notebooks: {path.name} failed: {first}", file=sys.stderr)
            return 1
        size = (out_dir / path.name).stat().st_size
        print(f"{path.name}: {secs:.0f} s, {size / 1e3:.0f} kB", file=sys.stderr)
        if size > MAX_BYTES:
            print(f"run_notebooks: {path.name} is {size / 1e6:.1f} MB (at most "
                  f"{MAX_BYTES / 1e6:g}): draw smaller figures", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
