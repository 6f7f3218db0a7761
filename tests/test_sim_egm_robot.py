"""SimEgmRobot: lag measured from simulation, holding still, limits, FK, initial state.

Timing convention of these tests: the EGM cycle k samples the references and the arm at
t_k = k T (k >= 1; the state at t_0 = 0 is the initial rest). Between t_k and t_{k+1}
the outputs show cycle k, so they are read at t_k + T/2.
"""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_pathfollow.models import HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.scenario import SimEgmStation
from drake_pathfollow.egm.egm_lag import EgmLagModel
from drake_pathfollow.station.sim_egm_robot import (
    LIMIT_STATUS_EFFORT,
    LIMIT_STATUS_POSITION,
    LIMIT_STATUS_SIZE,
    LIMIT_STATUS_STEP,
    LIMIT_STATUS_VELOCITY,
    EffortSaturationMonitor,
    SetInitialPositions,
    SimEgmRobot,
)

T = 0.004
H = 0.001  # plant time step
CONFIGS = {
    "8ms+6ms": SimEgmStation(delay=0.008, time_constant=0.006),
    "12ms+10ms": SimEgmStation(delay=0.012, time_constant=0.010),
}
Q_HOME = HomePositions("irb120")


class RampReference(LeafSystem):
    """q_ref = start + rate (t - t_start) on [t_start, t_stop], held outside; v_ref = rate
    inside, 0 outside. A step when rate is None: start + jump from t_start on."""

    def __init__(self, start, rate=None, jump=None, t_start=0.0, t_stop=math.inf):
        super().__init__()
        self._start = np.asarray(start, dtype=float)
        self._rate = None if rate is None else np.asarray(rate, dtype=float)
        self._jump = None if jump is None else np.asarray(jump, dtype=float)
        self._t_start, self._t_stop = t_start, t_stop
        self.DeclareVectorOutputPort("position", 6, self._CalcPosition)
        self.DeclareVectorOutputPort("velocity", 6, self._CalcVelocity)

    def Position(self, t):
        if self._rate is None:
            return self._start + (self._jump if t >= self._t_start else 0.0)
        return self._start + self._rate * (np.clip(t, self._t_start, self._t_stop)
                                           - self._t_start)

    def Velocity(self, t):
        if self._rate is None or not self._t_start <= t <= self._t_stop:
            return np.zeros(6)
        return self._rate.copy()

    def _CalcPosition(self, context, output):
        output.SetFromVector(self.Position(context.get_time()))

    def _CalcVelocity(self, context, output):
        output.SetFromVector(self.Velocity(context.get_time()))


@dataclasses.dataclass
class Run:
    times: np.ndarray  # t_k, k = 1..K
    q: np.ndarray  # position_measured at cycle k
    v: np.ndarray
    q_cmd: np.ndarray
    X_WE: list
    limit_status: np.ndarray  # per-cycle flags summed: cycles with each event
    reference: RampReference


def Simulate(config, reference, cycles, initial_positions=Q_HOME):
    builder = DiagramBuilder()
    robot = builder.AddSystem(SimEgmRobot(config, initial_positions=initial_positions))
    builder.AddSystem(reference)
    builder.Connect(reference.GetOutputPort("position"),
                    robot.GetInputPort("position_reference"))
    builder.Connect(reference.GetOutputPort("velocity"),
                    robot.GetInputPort("velocity_reference"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    robot_context = robot.GetMyContextFromRoot(simulator.get_context())
    times, q, v, q_cmd, X_WE = [], [], [], [], []
    status = np.zeros(LIMIT_STATUS_SIZE)
    for k in range(1, cycles + 1):
        simulator.AdvanceTo(k * T + T / 2)
        times.append(k * T)
        q.append(robot.GetOutputPort("position_measured").Eval(robot_context).copy())
        v.append(robot.GetOutputPort("velocity_measured").Eval(robot_context).copy())
        q_cmd.append(robot.GetOutputPort("position_commanded").Eval(robot_context).copy())
        # Eval of an abstract port returns the cache entry itself: copy it.
        X_WE.append(RigidTransform(
            robot.GetOutputPort("X_WE_measured").Eval(robot_context)))
        flags = robot.GetOutputPort("limit_status").Eval(robot_context)
        assert set(np.unique(flags)) <= {0.0, 1.0}
        status += flags
    return Run(np.array(times), np.array(q), np.array(v), np.array(q_cmd), X_WE, status,
               reference)


def LagModelSamples(config, reference, cycles, q0=Q_HOME):
    """The numpy lag model fed the same samples: what the kinematic station must be."""
    model = EgmLagModel(6, config.egm_period, config.delay, config.time_constant)
    model.reset(q0)
    out = [model.step(reference.Position(k * T), reference.Velocity(k * T))
           for k in range(1, cycles + 1)]
    return np.array([q for q, _ in out]), np.array([v for _, v in out])


def Crossing(times, y, level):
    """First time y crosses ``level`` (rising), interpolating log(1 - y) linearly: exact
    for samples of 1 - exp(-(t - t0)/tau), as a lagged step is."""
    i = int(np.flatnonzero(y >= level)[0])
    a, b = np.log(1 - y[i - 1]), np.log(1 - y[i])
    return times[i - 1] + (times[i] - times[i - 1]) * (np.log(1 - level) - a) / (b - a)


# Servo of the dynamic mode: inverse dynamics on the plant's own model, fed the command
# differenced for the plant's semi-implicit Euler step (EgmLagModel.servo_reference), so
# the arm lands on the command at every plant step up to rounding, as long as no joint
# torque reaches its effort limit. So the dynamic tests keep to small amplitudes and
# rates (a speed jump of amplitude / tau in one 1 ms step needs M amplitude / (tau h)),
# and the extra lag of the servo is measured at rounding level (~1e-17 s).
SERVO_EXTRA_LAG_BOUND = 1e-9


# A step sampled first at t_1 = T. Kinematic amplitude 0.01 rad stays below the step
# limit vmax T (4.36 rad/s * 4 ms = 0.017 rad on the IRB 120); dynamic 1e-4 rad.
@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("kinematic, amplitude", [(True, 0.01), (False, 1e-4)])
def test_step_follows_delay_and_time_constant(name, kinematic, amplitude):
    config = dataclasses.replace(CONFIGS[name], kinematic=kinematic)
    D, tau = config.delay, config.time_constant
    reference = RampReference(Q_HOME, jump=np.full(6, amplitude), t_start=T / 2)
    cycles = int((D + 8 * tau) / T) + 2
    run = Simulate(config, reference, cycles)
    y = (run.q - Q_HOME) / amplitude
    t_sampled = T  # the first cycle that sees the step
    moved = run.times[np.flatnonzero(np.abs(y).max(axis=1) > 1e-9)[0]]
    # The command leaves rest at t_1 + D, so the first cycle to measure it is the next.
    assert D < moved - t_sampled <= D + T
    for joint in range(6):
        t63 = Crossing(run.times, y[:, joint], 1 - math.exp(-1))
        extra = t63 - (t_sampled + D + tau)
        # Log-linear interpolation of an exact exponential: rounding only.
        assert abs(extra) < SERVO_EXTRA_LAG_BOUND, f"joint {joint}: extra lag {extra} s"
    if kinematic:
        q_model, v_model = LagModelSamples(config, reference, cycles)
        np.testing.assert_array_equal(run.q, q_model)
        np.testing.assert_array_equal(run.v, v_model)
    np.testing.assert_array_equal(run.limit_status, 0.0)


@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("kinematic", [True, False])
def test_ramp_lags_by_delay_plus_time_constant(name, kinematic):
    config = dataclasses.replace(CONFIGS[name], kinematic=kinematic)
    rate = np.array([0.02, -0.02, 0.01, 0.03, -0.03, 0.05])
    reference = RampReference(Q_HOME, rate=rate)
    cycles = 100  # 0.4 s: the start transient exp(-t/tau) ~ 4e-18 has died
    run = Simulate(config, reference, cycles)
    lag = run.times[-1] - (run.q[-1] - Q_HOME) / rate
    # The speed-interpolated ramp is lagged exactly by D + tau (EgmLagModel); the
    # servo adds its rounding-level lag.
    np.testing.assert_allclose(lag, config.delay + config.time_constant,
                               atol=SERVO_EXTRA_LAG_BOUND)
    if kinematic:
        # Reference samples at Drake's event times, k T to rounding: 1e-15 rad.
        q_model, v_model = LagModelSamples(config, reference, cycles)
        np.testing.assert_allclose(run.q, q_model, rtol=0, atol=1e-14)
        np.testing.assert_allclose(run.v, v_model, rtol=0, atol=1e-12)
        np.testing.assert_allclose(run.v[-1], rate, rtol=1e-12)
    else:
        # Plant speed: the secant of the command over a plant step, h/2 behind dy/dt.
        np.testing.assert_allclose(run.v[-1], rate, rtol=1e-9)


@pytest.mark.parametrize("kinematic", [True, False])
def test_holds_still_when_references_stop(kinematic):
    config = dataclasses.replace(CONFIGS["8ms+6ms"], kinematic=kinematic)
    rate = np.array([0.03, 0.02, -0.02, 0.04, 0.03, -0.05])
    reference = RampReference(Q_HOME, rate=rate, t_stop=0.2)
    run = Simulate(config, reference, cycles=375)  # to 1.5 s
    q_end = reference.Position(1.0)
    still = run.times >= 0.5
    # From 0.3 s after the stop, over 1 s: the lag has settled (exp(-0.3/0.006) ~ 2e-22)
    # and the gravity compensation is exact, so nothing moves beyond rounding.
    drift = np.abs(run.q[still] - run.q[still][0]).max()
    assert drift < 1e-12
    np.testing.assert_allclose(run.q[still][-1], q_end, atol=1e-12)
    assert np.abs(run.v[still]).max() < 1e-10


def test_position_reference_beyond_a_limit_is_clamped_and_reported():
    config = dataclasses.replace(CONFIGS["8ms+6ms"], kinematic=True)
    robot = SimEgmRobot(config)
    upper = robot.limits.position_upper
    start = Q_HOME.copy()
    start[1] = upper[1] - 0.005
    reference = RampReference(start, jump=np.array([0, 0.5, 0, 0, 0, 0]), t_start=0.0)
    run = Simulate(config, reference, cycles=50, initial_positions=start)
    assert run.q[:, 1].max() <= upper[1]
    assert run.q[-1, 1] == pytest.approx(upper[1], abs=1e-12)
    counts = run.limit_status[LIMIT_STATUS_POSITION]
    assert counts[1] == 50 and np.all(np.delete(counts, 1) == 0)
    np.testing.assert_array_equal(run.limit_status[LIMIT_STATUS_VELOCITY], 0)
    # 0.005 rad to the limit is less than one cycle's max step (0.017 rad): no step clamp.
    np.testing.assert_array_equal(run.limit_status[LIMIT_STATUS_STEP], 0)


@pytest.mark.parametrize("kinematic", [True, False])
def test_speed_above_the_max_is_clamped_and_reported(kinematic):
    config = dataclasses.replace(CONFIGS["8ms+6ms"], kinematic=kinematic)
    velocity_max = SimEgmRobot(config).limits.velocity
    rate = np.zeros(6)
    rate[2] = 2 * velocity_max[2]
    # 0.1 s at twice the max speed: 0.87 rad of the 3.1 rad range of joint 3 (-1.92 to
    # +1.22 rad from 0): it stays inside its position limits.
    reference = RampReference(Q_HOME, rate=rate)
    cycles = 25
    run = Simulate(config, reference, cycles)
    status = run.limit_status
    assert status[LIMIT_STATUS_VELOCITY][2] == cycles
    assert status[LIMIT_STATUS_STEP][2] == cycles
    assert np.all(np.delete(status[:18], [6 + 2, 12 + 2]) == 0)
    if not kinematic:
        # Reaching the max speed from rest within the lag's few ms needs more torque than
        # joint 3 has: reported too.
        assert status[LIMIT_STATUS_EFFORT][2] > 0
    # The command never steps more than the max speed allows in a cycle.
    steps = np.abs(np.diff(run.q_cmd[:, 2]))
    assert steps.max() <= velocity_max[2] * T * (1 + 1e-12)
    if kinematic:
        # The clamped references are a ramp at exactly the max speed, which the lag
        # approaches from below. (Dynamic: the speed jump at the start needs more torque
        # than the joints have; the saturated servo catches up past the max speed.)
        assert run.v[:, 2].max() <= velocity_max[2] * (1 + 1e-12)
        assert run.v[-1, 2] == pytest.approx(velocity_max[2], rel=1e-6)


def test_saturated_joint_torque_is_reported():
    config = CONFIGS["8ms+6ms"]
    # A 0.01 rad step on joint 2: the lag's speed jump of 0.01 / 6 ms = 1.7 rad/s within
    # one 1 ms plant step needs ~1700 rad/s^2, far beyond the 120 N m of joint 2.
    jump = np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.0])
    run = Simulate(config, RampReference(Q_HOME, jump=jump, t_start=T / 2), cycles=30)
    assert run.limit_status[LIMIT_STATUS_EFFORT][1] > 0
    np.testing.assert_array_equal(run.limit_status[:18], 0)
    # 1e-4 rad needs 1 % of that: no saturation (the step test above checks all zero).
    small = Simulate(config, RampReference(Q_HOME, jump=jump / 100, t_start=T / 2),
                     cycles=30)
    np.testing.assert_array_equal(small.limit_status, 0)


def test_effort_monitor_flags_each_cycle_once():
    monitor = EffortSaturationMonitor([1.0, 5.0], time_step=H, period=T)
    context = monitor.CreateDefaultContext()
    force = monitor.GetInputPort("generalized_force")
    simulator = Simulator(monitor, context)
    force.FixValue(context, [2.0, 2.0])  # joint 0 above its limit, joint 1 below
    simulator.AdvanceTo(T + T / 8)  # the steps at 0..4 ms saw it
    flags = monitor.GetOutputPort("saturation_flags")
    np.testing.assert_array_equal(flags.Eval(context), [1.0, 0.0])
    force.FixValue(context, [0.5, 0.5])
    simulator.AdvanceTo(2 * T + T / 8)  # cycle [4, 8) ms: its first step saturated
    np.testing.assert_array_equal(flags.Eval(context), [1.0, 0.0])
    simulator.AdvanceTo(3 * T + T / 8)
    np.testing.assert_array_equal(flags.Eval(context), [0.0, 0.0])


@pytest.mark.parametrize("kinematic", [True, False])
def test_X_WE_measured_is_fk_of_position_measured(kinematic):
    config = dataclasses.replace(CONFIGS["8ms+6ms"], kinematic=kinematic)
    reference = RampReference(Q_HOME, rate=np.array([0.5, 0.4, -0.3, 0.6, 0.5, -0.7]))
    run = Simulate(config, reference, cycles=40)
    plant = MakeRobotPlant("irb120", "sanding_tool")
    context = plant.CreateDefaultContext()
    for q, X_WE in zip(run.q[::10], run.X_WE[::10]):
        plant.SetPositions(context, q)
        X_expected = TcpFrame(plant).CalcPoseInWorld(context)
        np.testing.assert_allclose(X_WE.GetAsMatrix4(), X_expected.GetAsMatrix4(),
                                   atol=1e-14)
    assert not np.allclose(run.q[0], run.q[-1])  # the arm did move


@pytest.mark.parametrize("kinematic", [True, False])
def test_set_initial_positions_starts_at_rest_without_a_jump(kinematic):
    config = dataclasses.replace(CONFIGS["12ms+10ms"], kinematic=kinematic)
    robot = SimEgmRobot(config)
    context = robot.CreateDefaultContext()
    q1 = np.array([0.3, 0.2, -0.1, 0.5, 0.8, -0.4])
    SetInitialPositions(robot, context, q1)
    robot.GetInputPort("position_reference").FixValue(context, q1)
    robot.GetInputPort("velocity_reference").FixValue(context, np.zeros(6))
    np.testing.assert_array_equal(robot.GetOutputPort("position_measured").Eval(context), q1)
    np.testing.assert_array_equal(robot.GetOutputPort("position_commanded").Eval(context),
                                  q1)
    simulator = Simulator(robot, context)
    simulator.AdvanceTo(0.2)
    # Gravity compensation on the same model: no sag at all (rounding only).
    np.testing.assert_allclose(robot.GetOutputPort("position_measured").Eval(context), q1,
                               atol=1e-12)
    np.testing.assert_allclose(robot.GetOutputPort("velocity_measured").Eval(context), 0,
                               atol=1e-10)


def test_bad_inputs_are_refused():
    robot = SimEgmRobot(SimEgmStation(kinematic=True))
    context = robot.CreateDefaultContext()
    q = Q_HOME.copy()
    q[2] = 3.0
    with pytest.raises(ValueError, match=r"q\[2\] = 3.0 rad is outside the joint limits"):
        robot.SetInitialPositions(context, q)
    with pytest.raises(ValueError, match="must have 6 entries"):
        robot.SetInitialPositions(context, q[:5])
    with pytest.raises(ValueError, match="whole number of EGM cycles"):
        SimEgmRobot(SimEgmStation(delay=0.010, kinematic=True))
    with pytest.raises(ValueError, match="whole number of plant_time_step"):
        SimEgmRobot(SimEgmStation(plant_time_step=0.0015))
    with pytest.raises(ValueError, match="workpiece 'anvil'"):
        SimEgmRobot(SimEgmStation(kinematic=True), workpiece="anvil")


def test_default_context_rests_at_home():
    robot = SimEgmRobot(SimEgmStation())
    context = robot.CreateDefaultContext()
    np.testing.assert_array_equal(robot.GetOutputPort("position_measured").Eval(context),
                                  Q_HOME)
    np.testing.assert_array_equal(robot.GetOutputPort("limit_status").Eval(context),
                                  np.zeros(LIMIT_STATUS_SIZE))


# Joint 3 at 60 deg (within both arms' limits), the rest at 0: the IRB 1200's upper-arm box
# and forearm cylinder overlap there (for any joint 3 above 41.5 deg).
BENT_ELBOW = np.radians([0.0, 0.0, 60.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("robot", ["irb120", "irb1200"])
def test_the_arm_and_tool_never_touch_themselves(robot):
    station = SimEgmRobot(SimEgmStation(), robot=robot, initial_positions=BENT_ELBOW)
    context = station.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    np.testing.assert_allclose(
        station.plant.GetPositions(plant_context, station.robot_instance), BENT_ELBOW)
    query = station.GetOutputPort("query_object").Eval(context)
    assert query.ComputePointPairPenetration() == []


def test_the_irb1200_holds_a_bent_elbow():
    # Contact forces between its own links pushed joint 4 14 deg off its command (and the
    # tool 222 mm off a path); with them filtered the servo holds the command.
    builder = DiagramBuilder()
    robot = builder.AddSystem(SimEgmRobot(SimEgmStation(), robot="irb1200",
                                          initial_positions=BENT_ELBOW))
    reference = builder.AddSystem(RampReference(BENT_ELBOW, np.zeros(6)))
    builder.Connect(reference.GetOutputPort("position"),
                    robot.GetInputPort("position_reference"))
    builder.Connect(reference.GetOutputPort("velocity"),
                    robot.GetInputPort("velocity_reference"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.5)
    robot_context = robot.GetMyContextFromRoot(simulator.get_context())
    # At rest from the start with exact gravity compensation nothing moves beyond rounding
    # (as in test_holds_still_when_references_stop).
    np.testing.assert_allclose(
        robot.GetOutputPort("position_measured").Eval(robot_context), BENT_ELBOW,
        rtol=0, atol=1e-12)
