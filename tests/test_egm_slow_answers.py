"""Answers that go out a robot cycle or more after the message they answer are counted
(egm_answers_after_cycle) and, above 1 % of the ticks, warned of at the end of a run:
the controller ran those cycles on the correction before (an independent robot side
measured 8-19 % of the answers after its next send on a loaded PC, with nothing counted
or said)."""

import numpy as np

from drake_pathfollow.station.egm_station_handle import (
    SLOW_ANSWER_SHARE, SlowAnswersWarning)

from test_egm_driven_loop_clock import Cell


def test_the_count_is_of_answers_a_cycle_late_or_more():
    cell = Cell(np.zeros(6))
    try:
        # egm_period 4 ms, the robot's own cycle not yet known.
        assert cell.loop.RobotCycle() is None
        cell.loop.response_times = [0.001] * 95 + [0.0039] * 2 + [0.004, 0.0041, 0.012]
        assert cell.loop.Stats()["answers_after_cycle"] == 3
        cell.loop.response_times = [0.001] * 10
        assert cell.loop.Stats()["answers_after_cycle"] == 0
    finally:
        cell.Close()


def test_more_than_one_percent_of_slow_answers_is_warned():
    ticks = 10000
    below = {"egm_answers_after_cycle": int(SLOW_ANSWER_SHARE * ticks), "egm_ticks": ticks}
    assert SlowAnswersWarning(below) == ""
    above = {"egm_answers_after_cycle": 800, "egm_ticks": ticks,
             "egm_response_p99_s": 0.00714}
    text = SlowAnswersWarning(above)
    assert text.startswith("warning: 800 of 10000 answers (8.0 %) went out a robot cycle "
                           "or more after the message they answer")
    assert "answer time p99 7.14 ms" in text and "realtime_priority" in text
    assert SlowAnswersWarning({}) == ""
