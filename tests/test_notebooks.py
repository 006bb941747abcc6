"""The notebooks are committed executed at full size, their figures in them, with the
digest of the code that ran (`experiments/run_notebooks.py`); the suite runs each top to
bottom at its SMALL size."""

import json
import sys
from pathlib import Path

import nbformat
import pytest
from conftest import load_script

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
EXPECTED = ["01_walk_and_push", "02_stability_region", "03_training_sweeps",
            "04_time_step_convergence"]
runner = load_script("run_notebooks")


def test_every_notebook_is_there():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_executed_at_full_size_of_this_code(path):
    """Its outputs are of its code as committed: a code cell changed after the last run
    (`python experiments/run_notebooks.py NAME`) fails here. Text and PNG outputs only,
    no widget state, no error, a few MB at most."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    first = code[0].source.strip().splitlines()
    assert first[0] == "SMALL = False", "committed at full size (the suite sets True)"
    assert len(first) == 2 and first[1].startswith('ROBOT = "darwin_hp"'), \
        "... and the robot (its config and robot are built from ROBOT)"
    meta = nb.metadata.get("pushrec", {})
    assert meta.get("size") == "full", f"{path.name}: not executed at full size"
    assert meta.get("executed_code_sha256") == runner.code_digest(nb), \
        f"{path.name}: its code changed since it was executed (run experiments/run_notebooks.py)"
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    assert "widgets" not in nb.metadata
    for c in code:
        for out in c.outputs:
            assert out.output_type != "error", f"{path.name}: an error output"
            if out.output_type in ("display_data", "execute_result"):
                assert set(out.data) <= set(runner.KEEP_MIME), set(out.data)
    assert any("image/png" in o.get("data", {}) for c in code for o in c.outputs), \
        f"{path.name}: no figure"
    assert path.stat().st_size <= runner.MAX_BYTES
    # The package, the standard library and the plotting / array libraries: nothing from
    # experiments/ or tests/.
    text = "\n".join(c.source for c in code)
    assert "experiments" not in text and "sys.path" not in text


def test_a_changed_cell_changes_the_digest():
    nb = nbformat.read(NOTEBOOKS[0], as_version=4)
    before = runner.code_digest(nb)
    runner.set_small(nb, True)
    assert runner.code_digest(nb) == before          # the size switch is not the code
    cell = [c for c in nb.cells if c.cell_type == "code"][-1]
    cell.source += "\nprint('changed')"
    assert runner.code_digest(nb) != before


@pytest.fixture(scope="module")
def kernel_name(tmp_path_factory, monkeypatch_module):
    """A kernelspec for this interpreter (the project's venv), found before any other:
    the `python3` spec a venv installs runs whatever `python` is first on PATH."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / "pushrec-test"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "pushrec_jax tests", "language": "python"}))
    monkeypatch_module.setenv("JUPYTER_PATH", str(root))
    return "pushrec-test"


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


# Notebooks that run a test's program share that test's worker (an xdist group), one after
# the other, so the second loads the program from JAX's persistent cache instead of both
# compiling it at once: 01's four walks are `tests/test_walk_sim.py`'s (`make_mjx_walks`),
# 04's region at dt 0.002 is 02's standing one (none and default on 16 x 4). A group runs in
# this order: 04 first, since it starts at dt 0.004 while `tests/test_ppo.py`, on the other
# worker at the same time, settles the default standing start states that 02 starts with.
SHARES = {"01_walk_and_push": "test_walk_sim", "02_stability_region": "notebook_regions",
          "04_time_step_convergence": "notebook_regions"}
RUN_ORDER = sorted(NOTEBOOKS, key=lambda p: p.stem != "04_time_step_convergence")


@pytest.mark.slow
@pytest.mark.parametrize("path", [
    pytest.param(p, marks=pytest.mark.xdist_group(SHARES[p.stem])) if p.stem in SHARES else p
    for p in RUN_ORDER], ids=lambda p: p.stem)
def test_runs_top_to_bottom(path, tmp_path, kernel_name):
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    runner.set_small(nb, True)      # the suite's size; the committed outputs are cleared
    runner.clear(nb)
    client = NotebookClient(nb, timeout=1200, kernel_name=kernel_name,
                            resources={"metadata": {"path": str(path.parent)}})
    try:
        client.execute()   # raises CellExecutionError naming the cell and the traceback
    finally:
        nbformat.write(nb, tmp_path / path.name)   # the executed copy, for a look on failure
