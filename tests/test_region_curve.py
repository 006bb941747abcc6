"""Region against wall seconds: `figures.plot_region_against_time` and
`experiments/region_curve.py` (metric rows only: nothing compiles)."""

import json

import pytest
from conftest import load_script

from pushrec_jax.eval import figures

pytestmark = pytest.mark.unit
region_curve = load_script("region_curve")


def rows(walls, stand, walk):
    """metrics.jsonl rows: a validation every second row, as at train.checkpoint_every=2."""
    out = []
    for i, (t, s, w) in enumerate(zip(walls, stand, walk)):
        val = i % 2 == 1
        out.append({"episode": i, "wall_s": t, "validation_stand_ns2": s if val else None,
                    "validation_walk_ns2": w if val else None})
    return out


def run_folder(tmp_path, name, r):
    d = tmp_path / name
    d.mkdir()
    (d / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in r))
    return d


def test_the_figure_draws_each_run_at_its_validations(tmp_path):
    r = rows([10, 20, 30, 40], [7.0, 7.5, 8.0, 8.5], [5.0, 5.2, 5.4, 5.6])
    axes = figures.plot_region_against_time({"a": r}, None, {"stop": 8.85, "forward": 6.49})
    (stand,) = [ln for ln in axes[0].get_lines() if ln.get_label() == "a"]
    assert list(stand.get_xdata()) == [20, 40] and list(stand.get_ydata()) == [7.5, 8.5]
    (walk,) = [ln for ln in axes[1].get_lines() if ln.get_label() == "a"]
    assert list(walk.get_ydata()) == [5.2, 5.6]
    assert any(ln.get_label() == "target 6.49" for ln in axes[1].get_lines())
    import matplotlib.pyplot as plt
    plt.close("all")


def test_the_cli_writes_the_figure(tmp_path):
    a = run_folder(tmp_path, "s0", rows([10, 20], [7.0, 7.5], [5.0, 5.2]))
    b = run_folder(tmp_path, "s1", rows([12, 22], [7.1, 7.6], [5.1, 5.3]))
    out = tmp_path / "curve.png"
    assert region_curve.main([str(a), str(b), "--target", "8.85,6.49", "--out",
                              str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("args, what", [
    (["--target", "8.85"], "--target must be two numbers"),
    (["--target", "nan,1"], "--target must be two numbers"),
    (["--label", "x", "--label", "y"], "2 --label for 1 runs"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, what):
    a = run_folder(tmp_path, "s0", rows([10, 20], [7.0, 7.5], [5.0, 5.2]))
    out = tmp_path / "curve.png"
    with pytest.raises(SystemExit) as e:
        region_curve.main([str(a), *args, "--out", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert what in err and err.count("\n") == 1 and not out.exists()


def test_a_run_without_a_region_validation_is_refused(tmp_path, capsys):
    d = run_folder(tmp_path, "pushes", [{"episode": 0, "wall_s": 1.0,
                                         "validation_fitness": -5.0}])
    with pytest.raises(SystemExit) as e:
        region_curve.main([str(d), "--out", str(tmp_path / "c.png")])
    assert e.value.code == 2 and "no metrics.jsonl rows with a region" in (
        capsys.readouterr().err)
