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


def _Interrupt(run, signal_number, exit_code, timeout):
    """Sends ``signal_number`` to the ``run`` process and waits for it (killed if it
    outlives ``timeout``); checks its exit code and that it printed no traceback;
    returns (its stderr lines but Drake's INFO line of the Meshcat server, the seconds
    it took to end)."""
    sent = time.monotonic()
    try:
        run.send_signal(signal_number)
        _, err = run.communicate(timeout=timeout)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    took = time.monotonic() - sent
    assert run.returncode == exit_code, err
    assert "Traceback" not in err, err
    return [line for line in err.splitlines() if not line.startswith("INFO:drake:")], took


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
    except BaseException:
        run.kill()
        run.communicate()
        raise
    said, _ = _Interrupt(run, signal_number, exit_code, timeout=120)
    # One line says it.
    assert len(said) == 1 and said[0].startswith("interrupted:"), said
    assert signal.Signals(signal_number).name in said[0]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["path_completed"] is False
    # The log holds every sample the metrics counted, a header line above them.
    rows = (out / "log.csv").read_text().splitlines()
    assert rows[0].startswith("t,q_0,") and len(rows) - 1 == metrics["samples"] > 0
    assert (out / "log.npz").is_file() and (out / "speed.png").is_file()


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGINT, 130),
                                                      (signal.SIGTERM, 143)])
def test_a_signal_while_the_run_is_planned_stops_it_at_once_leaving_the_folder(
        tmp_path, signal_number, exit_code):
    # New-user QA: 10^5 points planned for 29 s whatever the signal, then the earlier
    # run's figures were removed and an empty run written in their place. The spiral
    # below plans for far longer than the signal takes to come.
    import numpy as np

    t = np.linspace(0.0, 40.0 * np.pi, 100_000)
    grow = 0.5 + t / (80.0 * np.pi)
    points = tmp_path / "spiral.csv"
    np.savetxt(points, np.column_stack([0.35 + 0.04 * grow * np.cos(t),
                                        0.04 * grow * np.sin(t), 0.15 + 2e-4 * t]),
               delimiter=",")
    out = tmp_path / "out"
    out.mkdir()
    earlier = {name: f"the earlier run's {name}" for name in ("metrics.json", "speed.png")}
    for name, text in earlier.items():
        (out / name).write_text(text)
    run = subprocess.Popen([*CLI, "simulate", "--points", str(points), "--speed", "0.05",
                            "--out", str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        line = run.stdout.readline()  # "points: ... read in the world frame": planning
        assert line.startswith("points:"), line
        time.sleep(1.0)
    except BaseException:
        run.kill()
        run.communicate()
        raise
    said, took = _Interrupt(run, signal_number, exit_code, timeout=60)
    assert said == [f"interrupted: {signal.Signals(signal_number).name} while the run "
                    "was being planned: nothing was run and the output folder is as it "
                    "was"], said
    # At once: not after the plan (bounded loosely, a loaded machine's scheduling).
    assert took < 20.0, took
    assert sorted(p.name for p in out.iterdir()) == sorted(earlier)
    for name, text in earlier.items():
        assert (out / name).read_text() == text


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


