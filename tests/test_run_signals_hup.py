"""SIGHUP (the terminal or ssh session going away) and SIGQUIT (Ctrl-\\) stop `run` and
`simulate` as SIGTERM does: the signal is recorded, the arm brought to rest, the outputs
written, and the exit code is 128 + the signal's number (129, 131), with one line on
stderr. Through the command line, each in its own process (test_cli_run's helpers)."""

import json
import signal

import numpy as np
import pytest

from test_cli_run import (
    CLI, FakeControllerEnded, LastCorrections, Process, StartFakeController, StartRun)


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGHUP, 129),
                                                      (signal.SIGQUIT, 131)])
def test_sighup_and_sigquit_mid_path_bring_the_arm_to_rest_and_write_everything(
        tmp_path, signal_number, exit_code):
    run, port = StartRun(tmp_path)
    fake = StartFakeController(port, tmp_path / "robot.csv")
    try:
        run.WaitFor("following the path")
        run.WaitFor(r"^t ")  # a chunk of the path done: the arm is moving
        run.process.send_signal(signal_number)
        code, out, err = run.Finish()
    finally:
        FakeControllerEnded(fake)
    assert code == exit_code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("interrupted:")
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["interrupted"] is True and not metrics["path_completed"]
    assert (tmp_path / "out" / "log.npz").is_file()
    # The robot's last correction commands zero speed (test_cli_run says why only the
    # last is looked at).
    assert not np.any(LastCorrections(tmp_path / "robot.csv", n=1))


def test_sighup_while_waiting_for_the_robot_ends_without_motion(tmp_path):
    run, _ = StartRun(tmp_path, "--connect-timeout", "30")
    run.process.send_signal(signal.SIGHUP)
    code, _, err = run.Finish()
    assert code == 129, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "nothing moved" in err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["samples"] == 0


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGHUP, 129),
                                                      (signal.SIGQUIT, 131)])
def test_sighup_and_sigquit_stop_simulate_and_write_its_outputs(
        kinematic_gear_flank, tmp_path, signal_number, exit_code):
    # --meshcat: at real time (3.5 s of path), so that the signal comes mid-run.
    run = Process(*CLI, "simulate", str(kinematic_gear_flank), "--meshcat", "--out",
                  str(tmp_path / "out"))
    run.WaitFor(r"^t ")
    run.process.send_signal(signal_number)
    code, _, err = run.Finish()
    assert code == exit_code, err
    # (Drake's own log line of the Meshcat server aside.)
    lines = [line for line in err.splitlines() if not line.startswith("INFO:drake:")]
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith("interrupted:") and signal.Signals(signal_number).name in err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["interrupted"] is True and not metrics["path_completed"]
    assert (tmp_path / "out" / "log.npz").is_file()
