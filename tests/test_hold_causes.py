"""Every cause of the holds said on the path, not only the latest's: the supervisor
counts its holds per cause, and the run's line names each (CI: a silence on the path
followed, in the same quarter second, by a hold of a loaded PC was said as the PC's
alone)."""

import numpy as np

from drake_pathfollow.egm.supervisor import SupervisorReason, SupervisorState
from drake_pathfollow.runs.simulate import DescribeHoldsOnThePath
from test_egm_station import Q0, Ticked

SILENT = "the robot went silent for watchdog_timeout"
BEHIND = ("the PC fell behind: it left max_missed_cycles robot cycles in a row "
          "unanswered")


def _HeldAndResumed(h, reason):
    assert h.State() == (SupervisorState.kHolding, reason)
    for _ in range(200):
        h.Tick(fresh=True, reference=h.Out("position_command"), velocity=np.zeros(6),
               reported=h.Out("position_command"))
        if h.State()[0] == SupervisorState.kOk:
            return
    raise AssertionError(f"never resumed from {reason!r}: {h.State()}")


def test_the_supervisor_counts_each_cause_of_its_holds():
    h = Ticked(watchdog_timeout=0.012, max_missed_cycles=5)
    h.Tick()
    assert h.supervisor.HoldCauseCounts(h.context) == {
        SILENT: 0, BEHIND: 0,
        "the upstream reference did not start from the held command": 0,
        "the control chain's reference was not finite": 0}
    # A silence (13 ms > the 12 ms watchdog), then the PC late for 5 cycles in a row.
    h.Tick(fresh=False, silence=0.013)
    _HeldAndResumed(h, SupervisorReason.kSilence)
    h.Tick(cycles=6, missed=5, reference=Q0, velocity=np.zeros(6))
    _HeldAndResumed(h, SupervisorReason.kMissedCycles)
    h.Tick(cycles=6, missed=5, reference=Q0, velocity=np.zeros(6))
    _HeldAndResumed(h, SupervisorReason.kMissedCycles)
    counts = h.supervisor.HoldCauseCounts(h.context)
    assert counts[SILENT] == 1 and counts[BEHIND] == 2
    assert sum(counts.values()) == h.supervisor.Counts(h.context)["holds"] == 3
    # The latest hold is the PC's; a resumed hold is not counted again when waiting for
    # the reference (a hold's second reason, not a new hold).
    assert h.supervisor.DescribeLastHold(h.context).endswith(BEHIND)


def test_the_line_names_every_cause_since_the_last_line():
    before = {SILENT: 1, BEHIND: 0}
    latest = f"at t = 7.100 s: {BEHIND}"
    # One hold: the latest's words say it all.
    assert DescribeHoldsOnThePath(1, before, {SILENT: 1, BEHIND: 1}, latest) == (
        f"the station held the arm on the path, the latest {latest}; the path goes on "
        "from where its command stopped")
    # Two of one cause: counted, the cause is the latest's.
    assert DescribeHoldsOnThePath(2, before, {SILENT: 1, BEHIND: 2}, latest) == (
        f"the station held the arm on the path (2 holds), the latest {latest}; the path "
        "goes on from where its command stopped")
    # A silence then the PC's: both, with their counts (the earlier silence before this
    # line's holds is not counted again).
    assert DescribeHoldsOnThePath(3, before, {SILENT: 2, BEHIND: 2}, latest) == (
        f"the station held the arm on the path (3 holds: 1 because {SILENT}; 2 because "
        f"{BEHIND}), the latest {latest}; the path goes on from where its command "
        "stopped")
    # A hold that became the station's stop (an outage, no resume): not "goes on".
    assert DescribeHoldsOnThePath(1, before, {SILENT: 2, BEHIND: 0}, latest,
                                  SupervisorState.kStopped) == (
        f"the station held the arm on the path, the latest {latest}; the hold ended in "
        "the station's stop")
    # Still holding: what comes of it is not known yet.
    assert DescribeHoldsOnThePath(1, before, {SILENT: 2, BEHIND: 0}, latest,
                                  SupervisorState.kHolding) == (
        f"the station held the arm on the path, the latest {latest}")


def test_the_summary_says_the_holds_by_cause(capsys):
    from drake_pathfollow.cli import PrintSummary

    base = {"path_completed": True, "cross_track_rms_m": 1e-6, "realtime_factor": 1.0,
            "egm_ticks": 2685, "egm_late_cycles": 0, "egm_lost_cycles": 0,
            "egm_clamped_cycles": 0}
    PrintSummary(dict(base, egm_holds=3, egm_hold_causes={BEHIND: 2, SILENT: 1}), [])
    out = capsys.readouterr().out
    assert f"holds 3 (2 because {BEHIND}; 1 because {SILENT}), clamped 0" in out, out
    PrintSummary(dict(base, egm_holds=0, egm_hold_causes={}), [])
    assert "holds 0, clamped 0" in capsys.readouterr().out
