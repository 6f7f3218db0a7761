"""SIGHUP (the terminal or ssh session going away) and SIGQUIT (Ctrl-\\) stop `simulate`
as SIGTERM does: the signal is recorded, the outputs written, and the exit code is 128 +
the signal's number (129, 131), with one line on stderr. (`run` mid-path and while it
waits: test_cli_run's signal tests, parametrized with them.)"""

import json
import signal

import pytest

from test_cli_run import (
    CLI, Process)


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
