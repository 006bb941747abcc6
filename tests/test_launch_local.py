"""`experiments/launch_local.py` and the perf probes' command lines (no process started)."""

import pytest
from conftest import load_script

pytestmark = pytest.mark.unit
launch_local = load_script("launch_local")
gather_cost = load_script("perf/gather_cost")


def test_each_process_gets_the_arguments_and_its_place():
    cmds = launch_local.commands(3, ["--preset", "quick"], 12345)
    for i, cmd in enumerate(cmds):
        assert "--distributed" in cmd
        assert cmd[2:4] == ["--preset", "quick"]
        assert cmd[cmd.index("--process-id") + 1] == str(i)
        assert cmd[cmd.index("--num-processes") + 1] == "3"
        assert cmd[cmd.index("--coordinator") + 1] == "127.0.0.1:12345"


def test_devices_and_gpus_per_process():
    envs = launch_local.environments(2, 3, True, base={"XLA_FLAGS": "--a=1"})
    assert [e["CUDA_VISIBLE_DEVICES"] for e in envs] == ["0", "1"]
    assert all(e["XLA_FLAGS"] == "--a=1 --xla_force_host_platform_device_count=3"
               for e in envs)
    assert "CUDA_VISIBLE_DEVICES" not in launch_local.environments(1, None, False, base={})[0]


def test_the_grace_is_train_es_timeout():
    assert launch_local.timeout_of([]) == 120
    assert launch_local.timeout_of(["--distributed-timeout", "7"]) == 7
    assert launch_local.timeout_of(["--distributed-timeout=9"]) == 9


@pytest.mark.parametrize("argv, what", [
    (["2", "--preset", "quick"], "usage: launch_local.py N"),
    (["0", "--"], "N must be >= 1"),
    (["2", "--devices-per-process", "0", "--"], "--devices-per-process must be >= 1"),
    (["2", "--", "--distributed-timeout", "x"], "--distributed-timeout must be an integer"),
])
def test_bad_launches_are_one_line_and_exit_2(capsys, argv, what):
    try:
        code = launch_local.main(argv)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and what in err and err.count("\n") == 1


@pytest.mark.parametrize("argv", [["--processes", "0"], ["--processes", "a,b"],
                                  ["--trials", "0"]])
def test_gather_cost_bad_input_is_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as e:
        gather_cost.main(argv)
    assert e.value.code == 2 and "gather_cost:" in capsys.readouterr().err
