"""End to end over loopback UDP: fake-controller in its own process playing the ABB
controller, the path-following diagram with the EGM station in this one, in real time."""

import signal
import socket
import subprocess
import sys

import pytest

from drake_pathfollow.run_on_robot import RunScenario
from drake_pathfollow.scenario import EgmStation, LoadScenario
from drake_pathfollow.simulate import SimulationError


def FreeUdpPort() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def ShortBladeScenario(port: int, passes: int = 1, **station):
    # One pass over the blade (60 mm) at 10 mm/s, starting 5 mm beside the path.
    # The fake controller's lag is 8 ms + 6 ms, plus one EGM cycle: the latency the
    # controller compensates (the EGM station cannot know it, as on a real cell).
    scenario = LoadScenario(data="""
path: {source: blade_raster, generator_args: {passes: PASSES}, speed: 0.01}
controller: {latency_compensation: 0.018}
start_offset: [0.0, -0.005, 0.0]
""".replace("PASSES", str(passes)))
    scenario.station = EgmStation(listen_host="127.0.0.1", listen_port=port,
                                  controller_host="127.0.0.1", **station)
    return scenario


class FakeControllerProcess:
    """`drake-pathfollow fake-controller` in a subprocess, stopped with SIGINT."""

    def __init__(self, port: int, *options: str):
        self.process = subprocess.Popen(
            [sys.executable, "-m", "drake_pathfollow.egm.fake_controller", "--target",
             f"127.0.0.1:{port}", "--duration", "60", *options],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def Stop(self) -> str:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        out, err = self.process.communicate(timeout=10)
        assert self.process.returncode == 0, err
        return out


@pytest.fixture
def port():
    return FreeUdpPort()


def test_short_blade_path_over_loopback(port, tmp_path):
    fake = FakeControllerProcess(port)
    try:
        result = RunScenario(ShortBladeScenario(port), out_dir=tmp_path, realtime=True,
                             save_figures=False)
    finally:
        summary = fake.Stop()
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["cross_track_rms_m"] <= 0.2e-3
    assert "applied=" in summary and "applied=0 " not in summary
    assert (tmp_path / "metrics.json").is_file()


def test_loss_and_jitter(port, tmp_path):
    # 5 % loss: three datagrams lost in a row (12 ms, the watchdog timeout) happen about
    # once in 8000 cycles, and jitter shortens the margin: on a lossy network the brief
    # holds must resume, so this cell is configured to.
    fake = FakeControllerProcess(port, "--loss", "0.05", "--jitter-ms", "2", "--seed", "3")
    try:
        result = RunScenario(ShortBladeScenario(port, resume_after_silence=True),
                             out_dir=tmp_path, realtime=True, save_figures=False)
    finally:
        summary = fake.Stop()
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["cross_track_max_overall_m"] <= 0.5e-3
    assert "dropped_by_loss=0 " not in summary


def test_silence_holds_then_resumes(port, tmp_path):
    # 200 ms without messages while the tool is on the path (SILENCE). The watchdog holds
    # (zero speed, position at the arm) from 12 ms into the silence, and resumes.
    fake = FakeControllerProcess(port, *SILENCE)
    try:
        result = RunScenario(ShortBladeScenario(port, passes=2, resume_after_silence=True),
                             out_dir=tmp_path, realtime=True, save_figures=False)
    finally:
        fake.Stop()
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    # Held at least for the silence minus the 12 ms timeout, (200 − 12) / 4 ≈ 47 cycles
    # (less a few for the realtime scheduling of a shared machine), and released within
    # 100 ms of the messages' return (measured: 47 to 67 cycles).
    assert 40 <= m["station_hold_ticks"] <= (200 + 100) / 4
    held = result.log.ik_status == 5
    assert abs(result.log.v_command[held]).max() == 0.0


# The silence is timed from the PC's first correction (its loop is running): the arm
# moves to the start (about 1.6 s with the settling) and follows two passes (about
# 13 s), so at 6 s the silence falls on the path with 4 s or more to spare either way.
# (Timed from the fake controller's start, it also depended on how long the PC took to
# build its diagram: one pass at 6.5 s left about 2 s each way, and one run in about
# ten failed.)
SILENCE = ("--silence-at", "6.0", "--silence-ms", "200", "--silence-from", "first-correction")


def test_silence_ends_the_run_when_not_resuming(port, tmp_path):
    fake = FakeControllerProcess(port, *SILENCE)
    try:
        with pytest.raises(SimulationError, match="watchdog") as failure:
            RunScenario(ShortBladeScenario(port, passes=2, resume_after_silence=False),
                        out_dir=tmp_path, realtime=True, save_figures=False)
    finally:
        fake.Stop()
    metrics = failure.value.metrics
    assert metrics is not None, "the silence came before the path started"
    assert not metrics["path_completed"]
    assert (tmp_path / "log.npz").is_file()


def test_a_hold_during_the_move_to_the_start_resumes_from_where_the_arm_stands(
        port, tmp_path):
    # 40 ms of silence (longer than the 12 ms watchdog timeout, shorter than an outage)
    # 0.8 s after the PC's first correction: the arm is in its move from home to the
    # start (about 2 s). The watchdog holds it; the move must go on from where the arm
    # stands, not from where its clock says the move would be (0.02 rad or more ahead,
    # which the watchdog refuses to pass, so the run would abort after abort_timeout).
    fake = FakeControllerProcess(port, "--silence-at", "0.8", "--silence-ms", "40",
                                 "--silence-from", "first-correction")
    said = []
    try:
        result = RunScenario(ShortBladeScenario(port, resume_after_silence=False),
                             out_dir=tmp_path, realtime=True, save_figures=False,
                             progress=said.append)
    finally:
        summary = fake.Stop()
    assert "silenced=0 " not in summary
    assert any("held" in line and "move" in line for line in said), said
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["cross_track_max_overall_m"] <= 0.5e-3


def test_run_refuses_to_start_with_motors_off(port, tmp_path):
    from drake_pathfollow.run_on_robot import RobotNotReady

    fake = FakeControllerProcess(port, "--motors-off")
    try:
        with pytest.raises(RobotNotReady, match="motors are off"):
            RunScenario(ShortBladeScenario(port), out_dir=tmp_path, realtime=True,
                        connect_timeout=3.0, save_figures=False)
    finally:
        summary = fake.Stop()
    # It never started: the PC only answered with the arm's own position (the controller
    # needs answers), and there is no run to log.
    assert "applied=" in summary
    assert not (tmp_path / "log.npz").exists()
