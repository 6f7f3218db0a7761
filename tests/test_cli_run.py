"""`drake-pathfollow run` and `drake-pathfollow fake-controller` through the command line,
each in its own process, as the README shows them: a run, the stops by SIGINT and
SIGTERM (mid-path and while waiting for the robot), and the addresses refused."""

import csv
import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drake_pathfollow.scenario import LoadScenario
from test_egm_end_to_end import StartJoints

# --listen and --controller set the station's addresses; the scenario resumes after a
# silence (on a loaded machine the fake controller's process itself stalls 60 ms and
# more now and then, an outage that ends a run that does not resume).
SCENARIO = """
path: {source: blade_raster, generator_args: {passes: 1}, speed: 0.02}
controller: {latency_compensation: 0.018}
start_offset: [0.0, -0.005, 0.0]
station: !EgmStation {resume_after_silence: true}
"""
CLI = [sys.executable, "-m", "drake_pathfollow.cli"]


class Process:
    """A command whose stdout is read line by line as it comes."""

    def __init__(self, *command):
        self.process = subprocess.Popen(list(command), stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
        self.lines = []

    def WaitFor(self, pattern: str, timeout: float = 60.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            match = re.search(pattern, line)
            if match:
                return match
        raise AssertionError(f"no line matching {pattern!r}: {''.join(self.lines)}")

    def Finish(self, timeout: float = 60.0):
        out, err = self.process.communicate(timeout=timeout)
        self.lines.append(out)
        return self.process.returncode, "".join(self.lines), err


def StartRun(tmp_path, *options):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO)
    run = Process(*CLI, "run", str(scenario), "--listen", "127.0.0.1:0", "--controller",
                  "127.0.0.1", "--out", str(tmp_path / "out"), *options)
    port = int(run.WaitFor(r"EGM messages on 127\.0\.0\.1:(\d+)").group(1))
    return run, port


def StartFakeController(port, log_csv, from_home=False):
    """The fake controller, its arm at the scenario's start pose (its move to the
    start then takes 0.8 s, not ~3.7 s from the home pose) unless ``from_home``."""
    joints = () if from_home else StartJoints(LoadScenario(data=SCENARIO))
    fake = Process(*CLI, "fake-controller", "--target", f"127.0.0.1:{port}",
                   "--duration", "60", "--log-csv", str(log_csv), *joints)
    fake.WaitFor("fake-controller: irb120 sending EGM")
    return fake


def FakeControllerEnded(fake):
    """The fake controller's output once its session has ended by itself: the run has
    stopped answering, so its comm timeout (1 s) ends it. Signalling it instead would race
    its own exit: a SIGINT that lands while the interpreter shuts down kills it."""
    try:
        code, out, err = fake.Finish(timeout=30)
    except subprocess.TimeoutExpired:
        fake.process.kill()
        code, out, err = fake.Finish()
        raise AssertionError(f"the fake controller did not end its session: {out}{err}")
    assert code == 0, (out, err)
    assert "(comm timeout): session ended" in out and " end=comm_timeout" in out, out
    return out


def LastCorrections(log_csv, n=3):
    with open(log_csv, newline="") as f:
        rows = [row for row in csv.DictReader(f) if row["applied"] == "1"]
    return np.array([[float(row[f"v_ref_{i}"]) for i in range(1, 7)] for row in rows[-n:]])


def test_run_and_fake_controller_through_the_cli(tmp_path):
    run, port = StartRun(tmp_path)
    # From the home pose: the whole move to the start, as a user's first run has it.
    fake = StartFakeController(port, tmp_path / "robot.csv", from_home=True)
    try:
        code, out, err = run.Finish(timeout=120)
    finally:
        summary = FakeControllerEnded(fake)
    assert code == 0, err
    assert "done: path completed" in out and "EGM:" in out
    assert "fake-controller summary:" in summary
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["path_completed"] and not metrics["interrupted"]
    assert metrics["egm_ticks"] > 1000


# SIGHUP: the terminal or ssh session gone; SIGQUIT: Ctrl-\; SIGTSTP: Ctrl-Z (a PC
# suspended while it drives the arm left the controller running on at its last speed:
# joint 5 went 11.6 deg past the last command). Each stops as SIGTERM does.
@pytest.mark.parametrize("signal_number, exit_code", [
    (signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGQUIT, 131),
    (signal.SIGTSTP, 148)])
def test_a_signal_mid_path_brings_the_arm_to_rest_and_writes_everything(
        tmp_path, signal_number, exit_code):
    run, port = StartRun(tmp_path)
    fake = StartFakeController(port, tmp_path / "robot.csv")
    try:
        run.WaitFor("following the path")
        time.sleep(1.0)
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
    # The robot's last correction commands zero speed. (Only the last: braking at the
    # acceleration limits is integrated over the cycles the PC missed, so on a loaded
    # machine rest can come with the session's final correction, without zeros after it.)
    assert not np.any(LastCorrections(tmp_path / "robot.csv", n=1))


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGINT, 130),
                                                      (signal.SIGHUP, 129)])
def test_a_signal_while_waiting_for_the_robot_ends_without_motion(tmp_path, signal_number,
                                                                  exit_code):
    # An earlier run's outputs in the folder: a run that never had a robot leaves them as
    # they were, by a signal as by the connect timeout (new-user audit: Ctrl-C while
    # waiting removed the last real-cell run's ten files for an empty run's three).
    earlier = {"metrics.json": '{"earlier": true}', "log.csv": "t\n0.0\n",
               "speed.png": "png"}
    (tmp_path / "out").mkdir()
    for name, text in earlier.items():
        (tmp_path / "out" / name).write_text(text)
    run, _ = StartRun(tmp_path, "--connect-timeout", "30")
    time.sleep(0.3)
    run.process.send_signal(signal_number)
    code, _, err = run.Finish()
    assert code == exit_code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "nothing moved" in err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(earlier)
    for name, text in earlier.items():
        assert (tmp_path / "out" / name).read_text() == text


@pytest.mark.parametrize("command", ["fake-controller", "run"])
def test_a_signal_as_a_command_ends_cannot_kill_it_while_it_exits(tmp_path, command):
    # The program (argv from sys.argv) ignores SIGINT and SIGTERM once its session or run
    # is over: the interpreter resets a Python handler (not an ignored signal) to the
    # default as it shuts down, so a signal landing then would kill it. Each signal is
    # sent to itself after the command has returned; the process must print and exit 0.
    args = {"fake-controller": ["fake-controller", "--target", "127.0.0.1:9",
                                "--duration", "0.02"],
            "run": ["run", "--listen", "127.0.0.1:0", "--controller", "127.0.0.1",
                    "--connect-timeout", "0.05", "--out", str(tmp_path / "out")]}[command]
    script = f"""
import os, signal, sys, time
from drake_pathfollow import cli
sys.argv = ["drake-pathfollow"] + {args!r}
code = cli.main()
for signal_number in (signal.SIGINT, signal.SIGTERM):
    assert signal.getsignal(signal_number) == signal.SIG_IGN, signal_number
    os.kill(os.getpid(), signal_number)
time.sleep(0.2)
print("exit code", code, flush=True)
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "exit code" in result.stdout and "Traceback" not in result.stderr


class PausedTerminalRun:
    """`drake-pathfollow run` with stdout and stderr on a pseudo-terminal, read up to its
    port line, then paused with Ctrl-S (XOFF) and the fake controller started at it."""

    def __init__(self, tmp_path):
        import os
        import pty

        scenario = tmp_path / "scenario.yaml"
        scenario.write_text(SCENARIO)
        self.master, slave = pty.openpty()
        self.process = subprocess.Popen(
            [*CLI, "run", str(scenario), "--listen", "127.0.0.1:0", "--controller",
             "127.0.0.1", "--out", str(tmp_path / "out"), "--connect-timeout", "60"],
            stdout=slave, stderr=slave, stdin=subprocess.DEVNULL)
        os.close(slave)
        self.said = b""
        while (b"EGM messages on 127.0.0.1:" not in self.said
               or not self.said.endswith(b"\n")):
            self.said += os.read(self.master, 4096)
        port = int(re.search(rb"EGM messages on 127\.0\.0\.1:(\d+)", self.said).group(1))
        os.write(self.master, b"\x13")  # Ctrl-S: the terminal takes no more output
        self.fake = StartFakeController(port, tmp_path / "robot.csv")

    def Resume(self) -> str:
        """Ctrl-Q, and everything the run says until it ends."""
        import os

        os.write(self.master, b"\x11")
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:  # EIO: the run has ended and closed its side
                break
            if not chunk:
                break
            self.said += chunk
        return self.said.decode(errors="replace")

    def Close(self):
        import os

        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        os.close(self.master)


def test_a_terminal_paused_with_ctrl_s_does_not_hold_up_the_run(tmp_path):
    # A terminal paused with Ctrl-S (or `| less` on its first page, an ssh link that
    # stalls): the run's prints blocked the thread that answers the robot, and the
    # controller ran the arm on at its last speed (an independent robot side: 2.97 deg,
    # 18 deg with a 6 s \CommTimeout). Here the run's stdout and stderr are a terminal
    # paused (XOFF) from its first line after the port on, until the robot's session
    # has ended: the run must drive the whole path meanwhile.
    run = PausedTerminalRun(tmp_path)
    try:
        FakeControllerEnded(run.fake)
        text = run.Resume()
        run.process.wait(timeout=60)
    finally:
        run.Close()
    assert run.process.returncode == 0, text
    assert "done: path completed" in text, text
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["path_completed"] and not metrics["interrupted"]


def test_a_run_started_with_its_stdout_closed_still_says_why_it_ends(tmp_path):
    # `drake-pathfollow run ... >&-`: Python has None for stdout, and the first print's
    # flush raised AttributeError (a traceback, exit 1, the reason lost).
    import os

    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO)
    done = subprocess.run(
        [*CLI, "run", str(scenario), "--listen", "127.0.0.1:0", "--controller", "127.0.0.1",
         "--out", str(tmp_path / "out"), "--connect-timeout", "0.5"],
        preexec_fn=lambda: os.close(1), stderr=subprocess.PIPE, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.startswith("error: ") and "within 0.5 s" in done.stderr, done.stderr


def test_a_finished_run_whose_terminal_is_paused_still_ends_on_a_signal(tmp_path):
    # Its output waiting for a terminal paused with Ctrl-S, a run whose path was done
    # took no SIGINT or SIGTERM until the terminal read again, and then exited 0 (an
    # independent robot side). The signal now ends it, the run's files written.
    run = PausedTerminalRun(tmp_path)
    try:
        FakeControllerEnded(run.fake)
        time.sleep(0.5)
        assert run.process.poll() is None  # waiting for the terminal
        run.process.send_signal(signal.SIGINT)
        run.process.wait(timeout=30)
    finally:
        run.Close()
    assert run.process.returncode == 130
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["path_completed"]
