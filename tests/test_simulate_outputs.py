"""What `drake-pathfollow simulate` leaves in --out when a signal stops it, each run in its
own process as a user starts it (a SIGINT or SIGTERM stops the run, which writes what it
has and exits 128 + the signal), and a live run paced to the wall clock: the tests of
simulate against the wall clock (tests/conftest.py REALTIME_MODULES); the rest of what it
leaves and says is in test_simulate_refusals_and_caps.py."""

import json
import re
import signal
import subprocess
import sys
import time

import pytest

from drake_pathfollow.models import ModelsDirectory

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]
# What a completed run writes (tests/test_cli.py's EXPECTED_FILES).
OUTPUTS = ["metrics.json", "log.npz", "log.csv", "meshcat.html", "path_3d.png",
           "path_top.png", "cross_track.png", "speed.png", "orientation_error.png",
           "ik_alpha.png"]


def Simulate(*arguments, timeout=300):
    return subprocess.run([*CLI, "simulate", *map(str, arguments)], capture_output=True,
                          text=True, timeout=timeout, check=False)


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGINT, 130),
                                                      (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_which_writes_what_it_has(tmp_path, signal_number,
                                                         exit_code):
    # The blade raster (35 s at 8 mm/s) on the dynamic station: far from done when the
    # signal comes after the first progress line.
    out = tmp_path / "out"
    run = subprocess.Popen([*CLI, "simulate", "--out", str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = run.stdout.readline()
            if not line:
                break
            lines.append(line)
            if re.match(r"t +\d+\.\d+ s +path", line):
                break
        else:
            raise AssertionError("no progress line: " + "".join(lines))
        run.send_signal(signal_number)
        _, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == exit_code, err
    assert "Traceback" not in err, err
    # One line says it (beside Drake's INFO line of the Meshcat server).
    said = [line for line in err.splitlines() if not line.startswith("INFO:drake:")]
    assert len(said) == 1 and said[0].startswith("interrupted:"), err
    assert signal.Signals(signal_number).name in said[0]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["path_completed"] is False
    # The log holds every sample the metrics counted, a header line above them.
    rows = (out / "log.csv").read_text().splitlines()
    assert rows[0].startswith("t,q_0,") and len(rows) - 1 == metrics["samples"] > 0
    assert (out / "log.npz").is_file() and (out / "speed.png").is_file()


@pytest.mark.parametrize("live", [False, True])
def test_a_live_run_is_drawn_at_real_time(live):
    # A short helix (0.1 turn, 25 mm at 50 mm/s, ~1.5 s with its ramps) on the kinematic
    # station, which runs many times faster than real time: live, it is paced to the
    # clock (its wall time at least its simulated time, less the pacing's slack).
    from pydrake.geometry import StartMeshcat

    from drake_pathfollow.runs.simulate import SimulateScenario
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "helix.yaml")
    scenario.path.generator_args = dict(scenario.path.generator_args, turns=0.1)
    scenario.path.speed = 0.05
    scenario.station.kinematic = True
    scenario.start_offset = [0.0, 0.0, 0.0]
    meshcat = StartMeshcat()
    result = SimulateScenario(scenario, meshcat=meshcat, live=live, save_figures=False)
    assert result.metrics["path_completed"], result.metrics["reasons"]
    # Simulated seconds per wall second: at most 1 (Drake's pacing lets it lag, never
    # lead), beyond the slack of the run's own start; the kinematic station alone runs
    # at 50-70 (bench_station), the loop above 10.
    realtime_factor = result.metrics["realtime_factor"]
    if live:
        assert realtime_factor <= 1.05, realtime_factor
    else:
        assert realtime_factor > 2.0, realtime_factor


