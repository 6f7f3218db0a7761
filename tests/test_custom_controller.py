"""A controller of one's own in the loop: BuildPathFollowingDiagram and SimulateScenario
take make_controller, a callable (scenario, plan) -> PathController (the base class of
drake_pathfollow.controllers.path_controller), instead of the scheme's factory."""

import dataclasses

import numpy as np
import pytest

from drake_pathfollow.controllers.path_controller import (
    ControllerCommand, PathController, ToolAtPathEnd)
from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.simulate import SimulateScenario, SimulationError
from drake_pathfollow.scenario import LoadScenario

# Convergence rate of the test's controller, 1/s.
GAIN = 2.0


class StraightProportional(PathController):
    """v along the path's tangent minus GAIN·p_DC; no rotation."""

    def CalcCommand(self, context, elapsed, reference):
        path = self.get_desired_path_input_port().Eval(context)
        sbar = float(self.get_sbar_c_input_port().Eval(context)[0])
        p_DC = np.asarray(self.get_p_DC_W_input_port().Eval(context))
        remaining = max(path.duration - sbar, 0.0) * path.speed
        speed = self.speed_profile(elapsed, remaining)
        tangent = path.velocity(sbar)
        v_WE = speed * tangent / np.linalg.norm(tangent) - GAIN * p_DC
        p_WE = self.get_X_WE_measured_input_port().Eval(context).translation()
        finished = remaining <= 1e-9 and speed == 0.0 and ToolAtPathEnd(path, p_WE)
        errors = np.array([np.nan, np.nan, np.linalg.norm(p_DC), np.nan, np.nan])
        return ControllerCommand(V_WE=np.concatenate([np.zeros(3), v_WE]), errors=errors,
                                 speed=speed, finished=finished)


def _Scenario():
    return LoadScenario(data="{workpiece: none, path: {speed: 0.01}, "
                             "start_offset: [0, 0, 0.002]}")


def _Path():
    s = np.linspace(0.0, 1.0, 20)
    points = np.stack([0.40 + 0.005 * np.sin(np.pi * s), -0.01 + 0.02 * s,
                       0.12 * np.ones_like(s)], axis=1)
    return DesiredPath.from_points(points, 0.01)


def _MakeController(calls):
    def Make(scenario, plan):
        calls.append((scenario, plan))
        control = scenario.controller
        return StraightProportional(
            speed=plan.path.speed, max_acceleration=control.max_acceleration,
            max_jerk=control.max_jerk, period=plan.period,
            offset=plan.station.bookkeeping_fraction * plan.period)
    return Make


def test_build_uses_the_callable_with_scenario_and_plan():
    calls = []
    scenario, path = _Scenario(), _Path()
    built = BuildPathFollowingDiagram(scenario, path=path, check_reachable=False,
                                      make_controller=_MakeController(calls))
    assert isinstance(built.controller, StraightProportional)
    assert built.diagram.GetSubsystemByName("controller") is built.controller
    ((given_scenario, plan),) = calls
    assert given_scenario is scenario and plan is built.plan and plan.path is path


def test_build_refuses_what_is_not_a_path_controller():
    with pytest.raises(TypeError, match="make_controller returned a str, not a "
                                        "PathController"):
        BuildPathFollowingDiagram(_Scenario(), path=_Path(), check_reachable=False,
                                  make_controller=lambda scenario, plan: "mine")


def test_simulate_runs_the_own_controller_to_the_end():
    calls = []
    result = SimulateScenario(_Scenario(), path=_Path(), save_figures=False,
                              make_controller=_MakeController(calls))
    assert len(calls) == 1 and isinstance(result.built.controller, StraightProportional)
    m = result.metrics
    assert m["path_completed"] is True
    # It converges at GAIN from 2 mm: within the contract's 0.5 mm after ln(4)/GAIN s,
    # plus the station's lag (18 ms) and the ramp from rest (v reaches 10 mm/s in 0.2 s,
    # max_acceleration 0.05 m/s²): a bound of three time constants.
    assert m["converged_at_s"] < 3.0 / GAIN
    # Steady on the path: the law's lag error v²κ·L/GAIN is under the contract's 0.5 mm
    # (κ ≤ 5 mm·π² / (20 mm)² = 123 /m at the bend, L = 18 ms of the station: 0.11 mm).
    assert m["cross_track_max_m"] <= 0.5e-3


class _ShortErrors(StraightProportional):
    """StraightProportional whose errors leave out the last two of ERROR_NAMES."""

    def CalcCommand(self, context, elapsed, reference):
        command = super().CalcCommand(context, elapsed, reference)
        return dataclasses.replace(command, errors=command.errors[:3])


def test_a_command_of_the_wrong_length_is_named_with_the_controller():
    def Make(scenario, plan):
        control = scenario.controller
        return _ShortErrors(speed=plan.path.speed, max_acceleration=control.max_acceleration,
                            max_jerk=control.max_jerk, period=plan.period,
                            offset=plan.station.bookkeeping_fraction * plan.period)
    # At its first tick, named, the run stopped (SimulationError) with what it logged.
    with pytest.raises(SimulationError, match=r"_ShortErrors.CalcCommand returned errors "
                                              r"of length 3, the contract needs 5 \(e1, e2"):
        SimulateScenario(_Scenario(), path=_Path(), save_figures=False,
                         make_controller=Make)
