"""What a control tick costs, and what the tick metric covers (issue #13).

The metric ``tick_compute_p50_s`` / ``_p99_s`` must time the whole chain of one tick:
the projection, the path controller and the differential IK. The recorder's publish at
the tick time runs before the diff IK's update and reads the controller's outputs, so a
timer inside the update alone would miss the projection and the controller. A
controller made slower by a known sleep shows whether the metric sees it.

No assertion here is on speed (the machine is shared): the bounds come from the sleep
put into the chain, and from counting calls.
"""

import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from pydrake.multibody.tree import JacobianWrtVariable

import drake_pathfollow.diagram as diagram_module
from drake_pathfollow.analysis.metrics import ComputeMetrics
from drake_pathfollow.control.differential_ik_bounds import JointVelocityBounds
from drake_pathfollow.control.differential_ik_parameters import DifferentialIKParameters
from drake_pathfollow.control.differential_ik_solvers import DrakeDifferentialIKSolver
from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.models import (
    GetRobotLimits,
    HomePositions,
    MakeRobotPlant,
    ModelsDirectory,
    TcpFrame,
)
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.station import sim_egm_robot

BLADE = ModelsDirectory() / "scenarios" / "blade_sanding.yaml"
# Simulated time per run: 50 ticks of 4 ms, enough for a median.
DURATION = 0.2
# Put into every controller command: the median tick must grow by it. sleep only ever
# sleeps longer; the bound leaves 0.5 ms for the rest of the two runs' ticks differing
# on a shared machine.
SLEEP = 0.002
MIN_INCREASE = 0.0015
PERIOD = 0.004
# The closed-form step against Drake's LP: both are the vertex q̇ = α J⁻¹V at the same
# binding bound, each from a backward-stable solve with J, so they agree to about
# cond(J)·ε·|q̇|·n = 1e3 · 2.2e-16 · 10 rad/s · 6 ≈ 1.3e-11 rad/s; ten times that.
MAX_CONDITION = 1e3
VELOCITY_TOLERANCE = 1.3e-10
# α = |q̇| / |J⁻¹V| for the same vertex (α ≤ 1): the same relative round-off,
# cond(J)·ε·n ≈ 1.3e-12, ten times that.
ALPHA_TOLERANCE = 1.3e-11


def RunMetrics(built, context):
    """The metrics of the run so far, as CollectRun computes them."""
    log = built.recorder.MakeRunLog(
        simulated_s=context.get_time(), wall_s=1.0, travel_axis_E=[1, 0, 0],
        approach_axis_E=[0, 0, 1], tick_compute_s=built.diff_ik.tick_compute_times())
    profile = built.controller.speed_profile
    return ComputeMetrics(log, built.path, stopping_distance=profile.stopping_distance)


def RunBlade(kinematic: bool, duration: float = DURATION):
    scenario = LoadScenario(filename=BLADE)
    scenario.station.kinematic = kinematic
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    simulator = Simulator(built.diagram)
    built.SetInitialConditions(simulator.get_mutable_context())
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    built.recorder.Close()
    return built, simulator.get_context()


def SlowControllers(monkeypatch, sleep: float) -> None:
    """Every controller the diagram builds sleeps ``sleep`` s in each CalcCommand."""
    make = diagram_module.MakePathController

    def MakeSlow(*args, **kwargs):
        controller = make(*args, **kwargs)
        cls = type(controller)
        calc = cls.CalcCommand

        def SlowCalcCommand(self, context, elapsed, reference):
            time.sleep(sleep)
            return calc(self, context, elapsed, reference)

        monkeypatch.setattr(cls, "CalcCommand", SlowCalcCommand)
        return controller

    monkeypatch.setattr(diagram_module, "MakePathController", MakeSlow)


def test_tick_metric_covers_the_controller(monkeypatch):
    built, context = RunBlade(kinematic=True)
    normal = RunMetrics(built, context)
    SlowControllers(monkeypatch, SLEEP)
    built, context = RunBlade(kinematic=True)
    slowed = RunMetrics(built, context)
    ticks = round(DURATION / built.plan.period)
    assert len(built.diff_ik.tick_compute_times()) == pytest.approx(ticks, abs=1)
    increase = slowed["tick_compute_p50_s"] - normal["tick_compute_p50_s"]
    assert increase >= MIN_INCREASE, (
        f"a {1e3 * SLEEP:g} ms sleep in the controller raised the tick p50 by only "
        f"{1e3 * increase:.3f} ms: the metric does not cover the controller")


class _Counter:
    def __init__(self):
        self.times = []

    def Wrap(self, cls, name, monkeypatch):
        function = cls.__dict__[name]

        def Counted(system, context, *args):
            self.times.append(context.get_time())
            return function(system, context, *args)

        monkeypatch.setattr(cls, name, Counted)


def test_servo_command_is_computed_once_per_plant_step(monkeypatch):
    # The servo command is Python and depends on time: anything that evaluates it
    # between plant steps (an integrator's stages) multiplies its cost.
    counter = _Counter()
    # Wrapped before the diagram is built: the systems bind their callbacks then.
    counter.Wrap(sim_egm_robot.EgmReferenceFilter, "_CalcServoCommand", monkeypatch)
    built, _ = RunBlade(kinematic=False, duration=0.1)
    step = built.plan.scenario.station.plant_time_step
    times = np.array(counter.times)
    steps = np.round(times / step)
    between = times[np.abs(times / step - steps) > 1e-6]
    assert between.size == 0, (
        f"{between.size} of {times.size} servo commands were computed between plant "
        f"steps (first at t = {between[:3]} s)")
    assert times.size == np.unique(steps).size, (
        f"{times.size} servo commands over {np.unique(steps).size} plant steps")


def test_closed_form_step_is_drakes_lp_optimum():
    """For a square, well-conditioned J, the diff IK answers without calling Drake
    (MaximumScalingStep); it must be the optimum Drake's LP gives, or no solution where
    Drake has none."""
    plant = MakeRobotPlant("irb120", "sanding_tool")
    frame_E = TcpFrame(plant)
    limits = GetRobotLimits(plant, plant.GetJointByName("joint_1").model_instance())
    parameters = DifferentialIKParameters(num_joints=6, limits=limits, period=PERIOD,
                                          nominal_positions=HomePositions("irb120"))
    closed_form = DrakeDifferentialIKSolver(parameters)
    drake = DrakeDifferentialIKSolver(parameters, closed_form=False)
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    rng = np.random.default_rng(13)
    lower, upper = limits.position_lower, limits.position_upper
    outcomes = {"full speed": 0, "scaled": 0, "none": 0}
    for case in range(400):
        q = lower + (upper - lower) * rng.uniform(0.02, 0.98, 6)
        plant.SetPositions(context, q)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), world, world)
        singular_values = np.linalg.svd(J, compute_uv=False)
        if singular_values[0] > MAX_CONDITION * singular_values[-1]:
            continue
        # Joint speeds q̇ up to twice the limits, and a previous command up to 1.1 a·h
        # away from q̇ per joint: some steps at full speed, some scaled by a velocity
        # or acceleration limit, some with no α at all; now and then no twist.
        v_target = rng.uniform(-1, 1, 6) * limits.velocity * rng.choice([0.3, 2.0])
        V = J @ v_target if case % 10 else np.zeros(6)
        v_previous = np.clip(
            v_target + rng.uniform(-1.1, 1.1, 6) * limits.acceleration * PERIOD,
            -limits.velocity, limits.velocity)
        v_lower, v_upper = JointVelocityBounds(parameters, q, PERIOD)
        ours = closed_form.Solve(q, v_previous, V, J, v_lower, v_upper, PERIOD)
        theirs = drake.Solve(q, v_previous, V, J, v_lower, v_upper, PERIOD)
        assert (ours is None) == (theirs is None), (
            f"case {case}: closed form {ours}, Drake {theirs}")
        if ours is None:
            outcomes["none"] += 1
            continue
        outcomes["full speed" if theirs.alpha == 1.0 else "scaled"] += 1
        np.testing.assert_allclose(ours.velocity, theirs.velocity, rtol=0,
                                   atol=VELOCITY_TOLERANCE)
        assert ours.alpha == pytest.approx(theirs.alpha, abs=ALPHA_TOLERANCE)
    assert min(outcomes.values()) >= 10, outcomes
