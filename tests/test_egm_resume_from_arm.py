"""A silence the run resumes from, with the link down both ways while the arm moves: the
controller keeps the last correction, speed included (EGM.md), so the arm runs on past
the command the PC held. Resuming from the held command pulled the arm back by what it
ran on (a fourth independent robot side: 0.1-0.3 deg after 20-70 ms drops); the run
resumes from where the arm stands, its command braked to rest from there and the chain
re-anchored with it (StationProfile.hold "follow_command"), whole diagram, real time."""

import numpy as np
import pytest

from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.station.egm_settings import OpenEgmTransport

from test_egm_end_to_end import LIMITS, ShortBladeScenario
from test_egm_ran_on_during_silence import PERIOD, RunOnRobot

# The link is down both ways for DOWN_FOR cycles from DOWN_FROM (robot cycles from its
# first message): 2 s in, on the path (the move to the start is its shortest, the arm
# standing at the start pose: 0.5 s and 0.3 s settling, after the period's measurement).
DOWN_FROM, DOWN_FOR = 500, 20
# The servo's first-order lag, s.
TAU = 0.02


class LaggingRunOnRobot(RunOnRobot):
    """Plays a controller whose servo follows its reference with a first-order lag TAU,
    the reference being the last correction extrapolated at that correction's speed
    while no newer one comes (it keeps the last speed); from cycle ``down_from`` for
    ``down_for`` cycles the link is down both ways (nothing sent, answers lost). A
    servo that lags does not jump to a stale answer: a silent cycle's answer that
    reaches it as the link comes back moves it back a fifth of the way in its cycle.
    ``arm`` is q of each cycle; ``answer_tm`` each answer's header.tm, ms (the PC's
    count of robot cycles)."""

    def __init__(self, q0, down_from, down_for):
        super().__init__(down_from, down_for, q0=q0)
        self.reference = (self.q.copy(), np.zeros(6), 0)
        self.answer_tm = []

    def _Move(self, cycle, answer):
        if answer is not None:
            self.answer_tm.append(answer.tm_ms)
            self.reference = (self.answers[-1][1], self.answers[-1][2], cycle)
        q_ref, v_ref, since = self.reference
        target = q_ref + v_ref * (cycle + 1 - since) * PERIOD
        self.q = self.q + (target - self.q) * (PERIOD / TAU)
        self.arm.append(self.q.copy())


def _Run(tmp_path):
    """(result, progress lines, robot) of the short blade run at 20 mm/s, resuming,
    against LaggingRunOnRobot standing at the start pose."""
    scenario = ShortBladeScenario(resume_after_silence=True)
    robot = LaggingRunOnRobot(PlanRun(scenario).q_start, DOWN_FROM, DOWN_FOR)
    transport = OpenEgmTransport(scenario.station)
    address = transport.local_address()
    lines = []

    def Progress(line):
        lines.append(line)
        if line.startswith("waiting for the robot's EGM messages") and robot._thread is None:
            robot.Start(address)

    try:
        result = RunScenario(scenario, out_dir=tmp_path / "run", transport=transport,
                             save_figures=False, progress=Progress)
    finally:
        robot.Close()
    return result, lines, robot


@pytest.mark.realtime
def test_a_silence_resumes_from_where_the_arm_ran_on_to(tmp_path):
    result, lines, robot = _Run(tmp_path)
    assert result.metrics["path_completed"], lines[-5:]
    arm = np.array(robot.arm)
    # The joints that ran on, and how far, over the outage.
    ran_on = arm[DOWN_FROM + DOWN_FOR - 1] - arm[DOWN_FROM - 1]
    moving = np.abs(ran_on) > np.radians(0.05)
    assert np.any(moving), np.degrees(ran_on)
    direction = np.sign(ran_on)
    assert any("past the last command while no new one reached the robot" in line
               and "the run resumes from there" in line for line in lines), lines
    assert result.metrics["egm_resumed_from_arm"] == 1
    # The answers after the outage: first, maybe, silent cycles' answers sent before
    # the PC had the robot's first message back (the held command, at rest: each takes
    # a fifth of the run-on back in its cycle, PERIOD / TAU, and more while the PC is
    # late after it: the race of F4), then the command braking from the arm.
    after = [(cycle, v) for cycle, _, v in robot.answers
             if cycle >= DOWN_FROM + DOWN_FOR]
    start = next((cycle for cycle, v in after if np.any(v)), None)
    assert start is not None, "no moving answer after the outage"
    stale = sum(1 for cycle, _ in after if cycle < start)
    rest = next(cycle for cycle, v in after if cycle > start and not np.any(v))
    # From the first answer braking from the arm until the command is at rest and a
    # little after (the servo catching up), and from the end of the outage when no
    # stale answer came first, the arm goes on the way it ran or stands; resuming from
    # the held command took all of the run-on back.
    since = start - 1 if stale else DOWN_FROM + DOWN_FOR - 1
    window = arm[since:rest + 10][:, moving] * direction[moving]
    pulled_back = np.max(np.maximum.accumulate(window, axis=0) - window, axis=0)
    assert np.all(pulled_back <= 0.05 * np.abs(ran_on[moving])), (
        stale, np.degrees(pulled_back), np.degrees(ran_on[moving]))
    # And the command brakes from the arm's speed within the acceleration limits: the
    # first moving answer one robot cycle of braking from the speed the arm kept (that
    # of the last answer before the outage; answers of silent cycles before it hold the
    # command at rest), then a cycle's braking per cycle to rest, the cycles the PC's
    # (its header.tm: a PC that fell behind answers a cycle later, covering both).
    # Braked over the silence's cycles, the arm was stopped in one.
    acceleration = np.asarray(LIMITS.acceleration)
    v_kept = [v for cycle, _, v in robot.answers if cycle < DOWN_FROM][-1]
    braking = [(tm / (1e3 * PERIOD), v) for (cycle, _, v), tm
               in zip(robot.answers, robot.answer_tm) if start <= cycle <= rest]
    assert len(braking) >= 2, "the command did not brake from the arm's speed"
    if not stale:  # (after stale answers the arm had slowed towards the held command)
        assert np.all(np.abs(braking[0][1] - v_kept) <= 1.5 * acceleration * PERIOD), (
            np.degrees(v_kept), np.degrees(braking[0][1]))
    for (c0, v0), (c1, v1) in zip(braking, braking[1:]):
        assert np.all(np.abs(v1 - v0) <= 1.01 * acceleration * PERIOD * round(c1 - c0)
                      + 1e-9), (c0, c1, np.degrees(v0), np.degrees(v1))
