"""MakeStation: ports, scenarios that must build and run, workpiece placement."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from drake_pathfollow.models import HomePositions
from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
from drake_pathfollow.station.make_station import (
    MakeRobotPlantForScenario,
    MakeStation,
    STATION_INPUT_PORTS,
    STATION_OUTPUT_PORTS,
)
from drake_pathfollow.station.sim_egm_robot import WORKPIECE_BODY_NAME


def _PortNames(station):
    inputs = {station.get_input_port(i).get_name()
              for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name()
               for i in range(station.num_output_ports())}
    return inputs, outputs


def _RunAtRest(station, q, duration=0.2):
    context = station.CreateDefaultContext()
    station.GetInputPort("position_reference").FixValue(context, q)
    station.GetInputPort("velocity_reference").FixValue(context, np.zeros(6))
    simulator = Simulator(station, context)
    simulator.AdvanceTo(duration)
    return context


@pytest.mark.parametrize("text, robot", [
    ("{}", "irb120"),
    ("{robot: irb1200}", "irb1200"),
    ("{workpiece: gear, station: !SimEgmStation {kinematic: true}}", "irb120"),
    ("{robot: irb1200, workpiece: none}", "irb1200"),
])
def test_station_builds_and_simulates(text, robot):
    scenario = LoadScenario(data=text)
    station = MakeStation(scenario).diagram
    assert station.get_name() == "station"
    assert _PortNames(station) == (set(STATION_INPUT_PORTS), set(STATION_OUTPUT_PORTS))
    q = HomePositions(robot)
    context = _RunAtRest(station, q)
    assert context.get_time() == pytest.approx(0.2)
    # Held at home: gravity compensation on the plant's own model (rounding only).
    np.testing.assert_allclose(station.GetOutputPort("position_measured").Eval(context), q,
                               atol=1e-12)
    np.testing.assert_array_equal(station.GetOutputPort("limit_status").Eval(context), 0)
    # The simulated controller never holds the arm and is always ready.
    assert station.GetOutputPort("supervisor_state").Eval(context)[0] == 0.0
    assert station.GetOutputPort("robot_ready").Eval(context)[0] == 1.0
    assert station.GetOutputPort("robot_status_text").Eval(context) == ""
    X_WE = station.GetOutputPort("X_WE_measured").Eval(context)
    plant = MakeRobotPlantForScenario(scenario)
    plant_context = plant.CreateDefaultContext()
    plant.SetPositions(plant_context, q)
    X_expected = plant.GetFrameByName("tcp").CalcPoseInWorld(plant_context)
    np.testing.assert_allclose(X_WE.GetAsMatrix4(), X_expected.GetAsMatrix4(), atol=1e-14)


def test_workpiece_sits_at_X_WP():
    scenario = LoadScenario(data="{workpiece: blade, X_WP: "
                            "{translation: [0.4, -0.1, 0.05], rpy: [0.1, -0.2, 0.3]}}")
    station = MakeStation(scenario).diagram
    sim_robot = station.GetSubsystemByName("sim_egm_robot")
    context = station.CreateDefaultContext()
    plant = sim_robot.plant
    plant_context = plant.GetMyContextFromRoot(context)
    body = plant.GetBodyByName(WORKPIECE_BODY_NAME)
    X_WP = plant.EvalBodyPoseInWorld(plant_context, body)
    X_expected = RigidTransform(RollPitchYaw([0.1, -0.2, 0.3]), [0.4, -0.1, 0.05])
    np.testing.assert_allclose(X_WP.GetAsMatrix4(), X_expected.GetAsMatrix4(), atol=1e-15)


def test_initial_joints_and_set_initial_positions():
    q1 = [0.2, 0.1, -0.1, 0.3, 0.6, -0.2]
    handle = MakeStation(LoadScenario(data=f"{{initial_joints: {q1}}}"))
    station = handle.diagram
    context = station.CreateDefaultContext()
    np.testing.assert_array_equal(
        station.GetOutputPort("position_measured").Eval(context), q1)
    q2 = np.array([-0.2, 0.3, 0.1, -0.3, 0.7, 0.2])
    handle.SetInitialPositions(context, q2)
    np.testing.assert_array_equal(
        station.GetOutputPort("position_measured").Eval(context), q2)
    simulator = Simulator(station, context)
    station.GetInputPort("position_reference").FixValue(context, q2)
    station.GetInputPort("velocity_reference").FixValue(context, np.zeros(6))
    simulator.AdvanceTo(0.05)
    np.testing.assert_allclose(station.GetOutputPort("position_measured").Eval(context), q2,
                               atol=1e-12)


def test_egm_station_has_the_station_ports_and_more():
    # The station does no I/O (the driving loop owns the socket): no port is bound.
    station = MakeStation(
        ScenarioReplace(LoadScenario(data="{}"), station=EgmStation())).diagram
    assert station.get_name() == "station"
    inputs, outputs = _PortNames(station)
    assert inputs == set(STATION_INPUT_PORTS)
    # ... and what it commands the robot, which the chain holds with (hold
    # "follow_command").
    assert outputs == {*STATION_OUTPUT_PORTS, "egm_sensor", "position_commanded",
                       "velocity_commanded"}
    # No robot yet: the safe default, the configured start (home here).
    context = station.CreateDefaultContext()
    np.testing.assert_array_equal(
        station.GetOutputPort("position_measured").Eval(context),
        HomePositions("irb120"))


def test_station_with_meshcat_draws_arm_tool_and_workpiece():
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()  # serves on localhost only
    station = MakeStation(LoadScenario(data="{}"), meshcat=meshcat).diagram
    _RunAtRest(station, HomePositions("irb120"), duration=0.05)
    for model in ("abb_irb120", "sanding_tool", "blade"):
        assert meshcat.HasPath(f"/drake/station/{model}"), model
    kinematic = dataclasses.replace(LoadScenario(data="{}").station, kinematic=True)
    scenario = ScenarioReplace(LoadScenario(data="{}"), station=kinematic)
    meshcat.Delete()
    station = MakeStation(scenario, meshcat=meshcat).diagram
    _RunAtRest(station, HomePositions("irb120"), duration=0.05)
    for model in ("abb_irb120", "sanding_tool", "blade"):
        assert meshcat.HasPath(f"/drake/station/{model}"), model
