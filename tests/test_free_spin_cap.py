"""The speed plan's angular cap with the tool_plane travel: the spin about the approach
axis is left to the joints (ToppraSpeedLimit's free_spin_axis_E, FreeSpinAxis), checked
against the cap by hand on a line in joint space; the led blade it used to hold to 9 mm/s."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from drake_pathfollow.models import ArmLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.planning.plan_run import FreeSpinAxis
from drake_pathfollow.planning.toppra_speed import ToppraSpeedLimit
from drake_pathfollow.scenario import LoadScenario, TravelSettingsOf

APPROACH_E = np.array([0.0, 0.0, 1.0])
MARGIN = 0.8
CAP = 1.5  # rad/s


@pytest.fixture(scope="module")
def arm():
    plant = MakeRobotPlant("irb120")
    return plant, TcpFrame(plant), ArmLimits(plant)


def _TurnPerMetre(plant, frame_E, q, dq):
    """(|ω'|, |ω' less its part about the approach axis|) at each row, by the Jacobian."""
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    whole, swing = [], []
    for qi, dqi in zip(q, dq):
        plant.SetPositions(context, qi)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), world, world)
        w = (J @ dqi)[:3]
        b = plant.CalcRelativeTransform(context, world, frame_E).rotation().matrix() \
            @ APPROACH_E
        whole.append(np.linalg.norm(w))
        swing.append(np.linalg.norm(w - (w @ b) * b))
    return np.array(whole), np.array(swing)


def test_the_cap_counts_the_spin_only_without_a_free_axis(arm):
    plant, frame_E, limits = arm
    # Joints 4 and 6 turning (the wrist bent at joint 5): the tool spins about its
    # approach axis (joint 6) and swings it (joint 4), 1 rad of each per metre of path.
    q0 = HomePositions("irb120") + np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.0])
    d = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 3.0])
    s = np.linspace(0.0, 0.05, 51)
    q, dq = q0 + np.outer(s, d), np.tile(d, (len(s), 1))
    whole, swing = _TurnPerMetre(plant, frame_E, q, dq)
    # The spin is most of the turn here, so the two caps differ by far more than the
    # LPs' tolerance.
    assert swing.max() < 0.5 * whole.min()
    moving = d != 0
    by_joints = MARGIN * np.min(limits.velocity[moving] / np.abs(d[moving]))
    kwargs = dict(velocity_limit=limits.velocity, acceleration_limit=limits.acceleration,
                  speed=10.0, max_acceleration=1.0, max_jerk=10.0, max_angular_speed=CAP)
    counted = ToppraSpeedLimit(plant, frame_E, s, q, dq, **kwargs)
    free = ToppraSpeedLimit(plant, frame_E, s, q, dq, free_spin_axis_E=APPROACH_E,
                            **kwargs)
    assert counted.fastest_constant_speed == pytest.approx(
        min(by_joints, MARGIN * CAP / whole.max()), rel=1e-9)
    assert free.fastest_constant_speed == pytest.approx(
        min(by_joints, MARGIN * CAP / swing.max()), rel=1e-9)
    assert free.fastest_constant_speed > 2.0 * counted.fastest_constant_speed
    assert [drop.cause for drop in counted.drops] == ["tool angular speed"]


def test_a_free_axis_must_be_a_unit_vector(arm):
    plant, frame_E, limits = arm
    q0 = HomePositions("irb120")
    s = np.linspace(0.0, 0.05, 11)
    q, dq = q0 + np.outer(s, np.ones(6)), np.ones((len(s), 6))
    with pytest.raises(ValueError, match="free_spin_axis_E must be a unit 3-vector"):
        ToppraSpeedLimit(plant, frame_E, s, q, dq, velocity_limit=limits.velocity,
                         acceleration_limit=limits.acceleration, speed=1.0,
                         max_acceleration=1.0, max_jerk=10.0,
                         free_spin_axis_E=[0.0, 0.0, 2.0])


def test_only_tool_plane_travel_leaves_the_spin_free():
    for travel, expected in (("tool_plane", [0.0, 0.0, 1.0]), ("tool_axis", None)):
        scenario = LoadScenario(data=f"{{controller: {{travel: {travel}}}}}")
        axis = FreeSpinAxis(scenario.controller, TravelSettingsOf(scenario.controller))
        assert (axis is None) if expected is None else axis.tolist() == expected
    baseline = LoadScenario(data="{controller: {scheme: time_tracking}}")
    assert FreeSpinAxis(baseline.controller, None) is None


@pytest.fixture(scope="module")
def led_blade_runs():
    """The blade raster with a 10° lead and heading hold, at 8 and at 20 mm/s."""
    from drake_pathfollow.models import ModelsDirectory
    from drake_pathfollow.runs.simulate import SimulateScenario

    runs = {}
    for speed in (0.008, 0.020):
        scenario = LoadScenario(
            filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
        scenario.path.speed = speed
        scenario.controller.lead_angle = np.radians(10.0)
        runs[speed] = SimulateScenario(scenario, save_figures=False).metrics
    return runs


def test_a_led_blade_runs_at_the_speed_its_joints_allow(led_blade_runs):
    # With a lead the second U-turn asks joint 4 to swing the approach axis over and the
    # held heading spins the tool about it: 1.07 rad/s at 9 mm/s, every joint under 18 %
    # of its limit. Counted by the cap, the plan held the blade to 9 mm/s (a drop from
    # 20 to 9 mm/s there, the speed's std 12 % of v), and with the plan lifted the
    # controller's cap left the heading 0.39 rad behind at 22 mm/s. Now the plan's bound
    # is the joints' (joint 4's acceleration, 23 mm/s) and the run at 20 mm/s keeps the
    # contract.
    m = led_blade_runs[0.020]
    v = m["speed_target_mps"]
    assert m["speed_fastest_constant_mps"] >= v
    assert m["speed_drops"] == []
    assert m["path_completed"], m["reasons"]
    assert m["tracking_cross_track_max_m"] <= 0.3e-3
    assert abs(m["speed_mean_mps"] - v) <= 0.01 * v
    assert m["speed_std_mps"] <= 0.02 * v
    assert m["ik_failed_ticks"] == 0
    # The heading lags its plan as a rate-limited loop does, by an error growing with
    # the rate it follows (∝ v): within twice that at 2.5 times the speed (the cap took
    # 73 times it at 2.75 times).
    slow = led_blade_runs[0.008]["orientation_error_max_rad"]
    assert m["orientation_error_max_rad"] <= 2.0 * (0.020 / 0.008) * slow
