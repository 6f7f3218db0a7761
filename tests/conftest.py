"""Fixtures shared by the test modules."""

import socket

import pytest

from drake_pathfollow.models import ModelsDirectory

# The contract's bound on the cross-track error once the tool is on the path (the
# closed-loop tests' `tracking_cross_track_max_m`), m.
TRACKING_BOUND = 0.3e-3

# Test modules that run against the wall clock: a real-time EGM session with a fake
# controller over UDP, a signal sent to a run at a time, a bound on how soon something
# happens, a live view. A loaded machine starves them (a fake controller that
# misses its cycles looks like a robot at 6 ms), so `make test` runs them after the
# rest has run on both cores, two at a time and never beside the rest (pytest -n 2 -m
# "not realtime", then pytest -n 2 -m "realtime and not alone", then pytest -m alone).
# A new module of that kind goes in this list.
REALTIME_MODULES = {
    "test_abb_robot_client_pc", "test_cli_run", "test_egm_end_to_end", "test_egm_qa6",
    "test_egm_independent_robot", "test_egm_start_stop_texts", "test_egm_station",
    "test_egm_transport",
    "test_fake_controller", "test_fake_controller_wait",
    "test_loop_timing", "test_run_end_time_limit", "test_study_inputs",
}
# (The in-process LagRobot's modules — test_run_end_on_robot, test_run_start_messages,
# test_run_approach_logged, test_egm_period_check, test_egm_start_backlog,
# test_egm_tm_jitter, test_egm_start_beyond_limit — run on both cores: the robot waits up
# to a cycle for each answer in the PC's own process, so the other worker's process does
# not starve it; they passed in full runs at a load of 4.7 on 2 cores.)
# Single tests of that kind in other modules (the notebook that runs an EGM session, the
# live view served while a run goes). The rest of test_readme_promises, and
# test_io_failures_qa6 (a file-size limit on a subprocess bounded at 300 s), run on both
# cores: none of it is timed against the wall clock.
REALTIME_TESTS = {
    "test_notebooks.py::test_notebook_runs[egm_station]",
    "test_readme_promises.py::"
    "test_meshcat_prints_the_live_view_and_still_writes_the_recording",
    "test_simulate_outputs.py::test_a_live_run_is_drawn_at_real_time[True]",
    "test_simulate_outputs.py::test_a_live_run_is_drawn_at_real_time[False]"}
# Two real-time tests side by side leave each other's fake controller on time: beside
# the other real-time modules in a loop, the blade path over loopback held 0 times in 8
# runs, the robot's longest cycle 6.6-12.6 ms (alone 5.5-8.5; beside the rest of the
# suite, even under SCHED_IDLE, up to 20 ms and 4 failures in 10: the rest's disk writes
# and process starts). The tests that load the machine on purpose (a core kept busy, a
# flood of datagrams) would starve the test beside them: they also run alone, last.
# The resume after a two-way drop is judged on the answers that reach a robot thread
# sharing the run's process: beside another real-time test (two busy loops alike), the
# silent cycles' answers the PC sends before it has the robot's first message back took
# the arm back before the PC saw it had run on (1 run in 2), a timing of that process,
# not the product's rule; alone, 0 in 10.
ALONE_TESTS = {
    "test_egm_end_to_end.py::test_the_path_keeps_its_speed_with_a_core_kept_busy",
    "test_egm_end_to_end.py::test_a_flood_from_another_host_does_not_stall_the_loop",
    "test_egm_resume_from_arm.py::test_a_silence_resumes_from_where_the_arm_ran_on_to"}
# The signals sent to `simulate` on a line it printed (the rest of test_simulate_outputs,
# test_run_signals_hup) and the studies (test_sweep, test_sweep_qa5: a LocalCluster, a
# sweep subprocess told to stop on a line it printed) run on both cores: each waits for
# what it was told, bounded by a timeout against a wait for ever, not a speed claim, so a
# loaded machine makes them slower, not wrong. (test_study_inputs stays alone: it checks
# that a Ctrl-C cancels the queued cases within one case's 1 s. Beside a LocalCluster's
# workers test_run_start_messages once missed its holds, 2026-12-17: its robot timed its
# seqno jumps from the move's plan, which a PC that fell behind outran; it now waits to
# see the PC at rest.)
# The rest runs with --dist loadscope: a module's tests on one worker, so that a module's
# fixtures (four raster runs in test_travel_modes) are made once, and the notebooks, each
# checking that nothing new appears beside them while it runs, never run side by side.


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = f"{item.path.name}::{item.name}"
        # An alone test is real-time too, whatever its module: never in the first part.
        if (item.path.stem in REALTIME_MODULES or name in REALTIME_TESTS
                or name in ALONE_TESTS):
            item.add_marker(pytest.mark.realtime)
        if name in ALONE_TESTS:
            item.add_marker(pytest.mark.alone)


@pytest.fixture(scope="session")
def kinematic_gear_flank(tmp_path_factory):
    # The 7 mm gear flank at 2 mm/s on the kinematic station: a whole run in seconds.
    text = (ModelsDirectory() / "scenarios" / "gear_flank.yaml").read_text()
    text = text.replace("station: !SimEgmStation", "station: !SimEgmStation\n  kinematic: true")
    filename = tmp_path_factory.mktemp("scenario") / "gear_flank_kinematic.yaml"
    filename.write_text(text)
    return filename


@pytest.fixture
def pc():
    """The PC's UDP socket on loopback: the address a fake controller sends to (the fake
    controller's tests)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()
