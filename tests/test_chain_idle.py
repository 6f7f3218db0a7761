"""The path chain idles while a real arm is first brought to the start pose: the
CommandSelector's ``path_selected`` is the ``active`` input of the projector, the
controller and the diff IK, and while it is low they compute nothing (the move's
references are what the station is sent, and the chain is started afresh at the path).
With the arm far from the path and moving at the move's speed the chain's projection was
a global search on every other tick: 4.8 ms of CPU a 4 ms tick, late cycles on an idle
PC. Each system against hand-set inputs, then a run from the home pose."""

import csv
import math

import numpy as np
import pytest

from drake_pathfollow.control.differential_ik_solution import DifferentialIKStatus
from drake_pathfollow.controllers.path_controller import ERROR_NAMES
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.systems.joint_move import CommandSelector
from drake_pathfollow.systems.run_recorder import PHASE_APPROACH, PHASE_PATH, RunRecorder

from test_differential_ik import (
    Q_GENERIC, FixInputs, MakeRobot, MakeSystem, Outputs, Step)
from test_path_following_systems import (
    LinePath, MakeProjector, _controller, _fix_controller_inputs)


@pytest.fixture(scope="module")
def robot():
    return MakeRobot()


@pytest.fixture(scope="module")
def line_path():
    return LinePath()


def test_an_idle_projector_searches_nothing_and_keeps_its_hint(line_path):
    projector, context = MakeProjector(line_path, [0.031, 0.002, -0.001])
    projector.get_active_input_port().FixValue(context, [0.0])
    for port in (projector.get_sbar_c_output_port(), projector.get_p_WD_output_port(),
                 projector.get_p_DC_W_output_port(), projector.get_distance_output_port()):
        assert np.all(np.isnan(port.Eval(context)))
    assert projector.get_segment_output_port().Eval(context)[0] == -1
    # The hint stays "none yet": the first projection once active is still global.
    state = projector.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_array_equal(state.get_vector(0).value(), [0.0, 0.0])
    # Active again: the foot point of (0.031, 0.002, −0.001) on the X axis, s̄ = 3.1 s.
    projector.get_active_input_port().FixValue(context, [1.0])
    assert projector.get_sbar_c_output_port().Eval(context)[0] == pytest.approx(3.1,
                                                                                 abs=1e-9)


def test_an_idle_controller_commands_nothing_and_keeps_its_state(line_path):
    controller = _controller()
    context = controller.CreateDefaultContext()
    # 2 mm beside the path: an active controller turns and moves towards it.
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.002, 0.0])
    active = controller.get_V_WE_desired_output_port().Eval(context).copy()
    assert np.linalg.norm(active[3:]) > 0.5 * line_path.speed
    controller.get_active_input_port().FixValue(context, [0.0])
    np.testing.assert_array_equal(controller.get_V_WE_desired_output_port().Eval(context),
                                  np.zeros(6))
    assert np.all(np.isnan(controller.get_errors_output_port().Eval(context)))
    assert len(controller.get_errors_output_port().Eval(context)) == len(ERROR_NAMES)
    assert controller.get_speed_command_output_port().Eval(context)[0] == 0.0
    assert controller.get_finished_output_port().Eval(context)[0] == 0.0
    # Its clock (the time since the motion started) and the rest of its state stand.
    before = context.get_discrete_state(0).value().copy()
    after = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).value()
    np.testing.assert_array_equal(after, before)
    # Active again: the same command as before it idled.
    controller.get_active_input_port().FixValue(context, [1.0])
    np.testing.assert_array_equal(controller.get_V_WE_desired_output_port().Eval(context),
                                  active)


def test_an_idle_diff_ik_solves_nothing_and_keeps_its_commands(robot):
    dik = MakeSystem(robot)
    context = dik.CreateDefaultContext()
    dik.SetInitialPositions(context, Q_GENERIC, velocity_command=np.full(6, 0.05))
    # A twist that is not a number: evaluated, the tick would brake and flag it (the
    # non-finite input's rule); idle, it is not even read.
    FixInputs(dik, context, np.full(6, math.nan), Q_GENERIC + 0.01)
    dik.get_active_input_port().FixValue(context, [0.0])
    for _ in range(3):
        dik.ForcedPublish(context)
        Step(dik, context)
    velocity, position, alpha, status = Outputs(dik, context)
    np.testing.assert_array_equal(velocity, np.full(6, 0.05))
    np.testing.assert_array_equal(position, Q_GENERIC)
    assert alpha == 1.0 and status == DifferentialIKStatus.kSolutionFound
    assert dik.tick_compute_times() == []
    # Active, with a twist: q̇ = J(q)⁻¹ V from the commands it kept (within a·h of the
    # 0.05 rad/s it kept, so the acceleration limit does not bind).
    V_WE_desired = np.array([0.011, -0.023, 0.017, 0.013, -0.007, 0.019]) * 0.4
    dik.get_active_input_port().FixValue(context, [1.0])
    FixInputs(dik, context, V_WE_desired, Q_GENERIC)
    Step(dik, context)
    velocity, position, _, status = Outputs(dik, context)
    assert status == DifferentialIKStatus.kSolutionFound
    assert np.abs(velocity - 0.05).max() > 1e-6


def test_the_selector_says_which_references_it_passes():
    selector = CommandSelector(6, CommandSelector.MOVE)
    context = selector.CreateDefaultContext()
    for name, value in (("move_position", 1.0), ("move_velocity", 2.0),
                        ("path_position", 3.0), ("path_velocity", 4.0)):
        selector.GetInputPort(name).FixValue(context, np.full(6, value))
    assert selector.get_path_selected_output_port().Eval(context)[0] == 0.0
    assert selector.GetOutputPort("velocity_reference").Eval(context)[0] == 2.0
    selector.SetMode(context, CommandSelector.PATH)
    assert selector.get_path_selected_output_port().Eval(context)[0] == 1.0
    assert selector.GetOutputPort("velocity_reference").Eval(context)[0] == 4.0


def test_a_run_from_home_projects_only_on_the_path_and_logs_the_moves_commands(
        tmp_path, monkeypatch):
    # The 7 mm gear flank on the kinematic station, the arm starting at its home pose:
    # hundreds of ticks of the move to the start pose, then the path.
    projections = []
    project = DesiredPath.project

    def CountedProject(self, *args, **kwargs):
        projections.append(1)
        return project(self, *args, **kwargs)

    monkeypatch.setattr(DesiredPath, "project", CountedProject)
    # The projections made by then, when each phase begins (the move's, the path's).
    at_phase = {}
    set_phase = RunRecorder.SetPhase

    def CountedSetPhase(self, phase):
        at_phase[phase] = len(projections)
        return set_phase(self, phase)

    monkeypatch.setattr(RunRecorder, "SetPhase", CountedSetPhase)
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    scenario.station.kinematic = True
    result = RunScenario(scenario, out_dir=tmp_path, realtime=False, save_figures=False)
    assert result.metrics["path_completed"], result.metrics["reasons"]
    with open(tmp_path / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    approach = [row for row in rows if row["phase"] == "0"]
    path = [row for row in rows if row["phase"] == "1"]
    assert len(approach) > 200
    # None while the arm moved (the hand-over's own, for the path's start, at most).
    assert at_phase[PHASE_PATH] - at_phase[PHASE_APPROACH] <= 1, at_phase
    # The approach's rows: no foot point, no law; the commands are the move's, which the
    # arm followed (the kinematic station puts the arm at its command).
    for name in ("sbar_c", "p_DC_W_0", "errors_2"):  # errors_2: cross-track
        assert all(math.isnan(float(row[name])) for row in approach), name
        assert not any(math.isnan(float(row[name])) for row in path), name
    v_command = np.array([[float(row[f"v_command_{i}"]) for i in range(6)]
                          for row in approach])
    assert np.abs(v_command).max() > 0.1  # rad/s: the move, not an idle chain at rest
