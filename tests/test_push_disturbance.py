"""A push on the simulated tool (disturbances.pushes): a force on the tool body through
the plant's applied spatial force input, checked at load, refused on the robot; the arm
yields as its servo's stiffness predicts, the run completes and the metrics' excursions
show it."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.integrate import solve_ivp

from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.scenario import LoadScenario, ScenarioError

# A 30 mm pass at 10 mm/s, the tool started on it.
BASE = ("workpiece: none, X_WP: {translation: [0.35, -0.06, 0.12]}, "
        "path: {source: raster, generator_args: {passes: 1, pass_length: 0.03}, "
        "speed: 0.01}")
PUSH_AT, PUSH_DURATION, PUSH_FORCE = 1.5, 0.1, 10.0


def _PathFrame(path, sbar):
    _, velocity, _, normal = path.PointFrame(sbar)
    x = velocity / np.linalg.norm(velocity)
    z = normal - (normal @ x) * x
    z /= np.linalg.norm(z)
    return x, np.cross(z, x), z


def _PulsePeak(kp, kd, duration):
    """Peak (and its time) of x'' + kd x' + kp x = 1 on [0, duration], 0 after."""
    solution = solve_ivp(
        lambda t, s: [s[1], (1.0 if t < duration else 0.0) - kd * s[1] - kp * s[0]],
        [0.0, 1.0], [0.0, 0.0], max_step=1e-4)
    i = int(np.argmax(solution.y[0]))
    return solution.y[0][i], solution.t[i]


def test_push_moves_the_tool_by_the_servo_compliance_and_the_run_recovers():
    scenario = LoadScenario(data="{%s, disturbances: {pushes: [{at: %g, force: [0, %g, 0], "
                                 "duration: %g, frame: path}]}}"
                                 % (BASE, PUSH_AT, PUSH_FORCE, PUSH_DURATION))
    result = SimulateScenario(scenario, save_figures=False)
    m, log, built = result.metrics, result.log, result.built
    assert m["path_completed"] is True
    # The prediction: under inverse dynamics with gravity compensation on the same model,
    # each joint error obeys ë + kd ė + kp e = M⁻¹ Jᵀ F, so the TCP moves by
    # J M⁻¹ Jᵀ F · x(t) with x the unit pulse's response of that oscillator.
    station = scenario.station
    plant, frame_E = built.plan.plant, built.plan.frame_E
    k = int(np.searchsorted(log.t, PUSH_AT))
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, log.q[k])
    J = plant.CalcJacobianTranslationalVelocity(
        context, JacobianWrtVariable.kV, frame_E, [0, 0, 0], plant.world_frame(),
        plant.world_frame())
    compliance = J @ np.linalg.solve(plant.CalcMassMatrix(context), J.T)
    _, y, _ = _PathFrame(built.path, float(np.ravel(log.sbar_c[k])[0]))
    peak, peak_time = _PulsePeak(station.servo_kp, station.servo_kd, PUSH_DURATION)
    predicted = compliance @ (PUSH_FORCE * y) * peak
    # Meanwhile the controller steers the reference back at |beta_s| (the tool's error
    # shrinks by about |beta_s|·t_peak by the peak), and the tool was within the
    # contract's 0.5 mm of the path before it.
    tolerance = (abs(scenario.controller.beta_s) * peak_time * np.linalg.norm(predicted)
                 + 0.5e-3)
    assert m["excursion_max_m"] == pytest.approx(np.linalg.norm(predicted), abs=tolerance)
    # Pushed the way the force points (sideways in the path frame, as J M⁻¹ Jᵀ turns it).
    during = (log.t >= PUSH_AT) & (log.t <= PUSH_AT + 3 * peak_time)
    worst = np.argmax(np.linalg.norm(log.p_DC_W[during], axis=1))
    offset = log.p_DC_W[during][worst]
    assert offset @ predicted / (np.linalg.norm(offset) * np.linalg.norm(predicted)) > 0.9
    assert m["excursions"] >= 1
    assert 0.0 < m["recovery_time_max_s"] < 10.0


def test_several_pushes_in_the_world_frame():
    scenario = LoadScenario(data="{%s, disturbances: {pushes: ["
                                 "{at: 1.0, force: [0, 0, 10], duration: 0.05}, "
                                 "{at: 2.0, force: [0, 0, -10], duration: 0.05}]}}" % BASE)
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    push = built.tool_push
    assert push is not None
    np.testing.assert_array_equal(push.Force(1.02), [0, 0, 10])
    np.testing.assert_array_equal(push.Force(1.5), [0, 0, 0])
    np.testing.assert_array_equal(push.Force(2.04), [0, 0, -10])
    result = SimulateScenario(scenario, save_figures=False)
    assert result.metrics["path_completed"] is True
    assert result.metrics["excursions"] >= 2


@pytest.mark.parametrize("disturbances, message", [
    ("{pushes: [{at: 1.0, force: [0, 20, 0], duration: 0.0}]}",
     r"disturbances.pushes\[0\].duration must be > 0 s"),
    ("{pushes: [{at: 1.0, force: [0, 20, 0]}, {at: -1.0, force: [0, 20, 0]}]}",
     r"disturbances.pushes\[1\].at must be >= 0 s"),
    ("{pushes: [{at: 1.0, force: [0, .inf, 0]}]}",
     r"disturbances.pushes\[0\].force.*finite"),
    ("{pushes: [{at: 1.0, force: [0, 20]}]}",
     r"disturbances.pushes\[0\].force must be 3 finite numbers"),
    ("{pushes: [{at: 1.0, force: [0, 20, 0], frame: tool}]}",
     r"disturbances.pushes\[0\].frame 'tool' is not one of world, path"),
    ("{pushes: [{at: 1.0, forse: [0, 20, 0]}]}",
     r"unknown key 'disturbances.pushes\[0\].forse'"),
])
def test_pushes_checked_at_load(disturbances, message):
    with pytest.raises(ScenarioError, match=message):
        LoadScenario(data="{%s, disturbances: %s}" % (BASE, disturbances))


def test_push_refused_on_the_robot_and_on_a_kinematic_arm():
    push = "disturbances: {pushes: [{at: 1.0, force: [0, 20, 0]}]}"
    with pytest.raises(ScenarioError, match="a real arm is pushed by hand"):
        LoadScenario(data="{%s, station: !EgmStation {listen_port: 0}, %s}" % (BASE, push))
    with pytest.raises(ScenarioError, match="disturbances.pushes need station.kinematic "
                                            "false"):
        LoadScenario(data="{%s, station: !SimEgmStation {kinematic: true}, %s}"
                     % (BASE, push))


def test_push_after_the_run_is_refused_naming_it():
    scenario = LoadScenario(data="{%s, disturbances: {pushes: [{at: 1.0, force: [0, 1, 0]},"
                                 " {at: 100.0, force: [0, 1, 0]}]}}" % BASE)
    with pytest.raises(ScenarioError, match=r"disturbances.pushes\[1\]: at \+ duration "
                                            r"\(100.1 s\) must be within the run"):
        BuildPathFollowingDiagram(scenario, check_reachable=False)



def test_a_push_that_puts_the_foot_point_at_a_short_paths_end_does_not_end_the_path():
    # Fourth new-user round: a 15 N push 1.6 mm into the shipped 7 mm gear flank (at
    # 5.5 s, after its approach from 10 mm) threw the tool 27 mm off; from there the
    # path's closest point was its end, the return to the end point latched, and the
    # last 5.4 mm were cut as a chord 0.3-0.4 mm off the path at zero commanded speed,
    # said as "path completed". The return latches only with the tool within
    # RETURN_LATCH_LATERAL across the end tangent: the tool comes back onto the path and
    # follows the rest of it at its speed.
    from drake_pathfollow.analysis.metrics import TrackingSignals
    from drake_pathfollow.models import ModelsDirectory
    from drake_pathfollow.scenario import PushConfig

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    push = PushConfig(at=5.5, force=[0.0, 15.0, 0.0], duration=0.1, frame="path")
    scenario.disturbances.pushes = [push]
    result = SimulateScenario(scenario, save_figures=False)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["excursion_max_m"] > 0.01  # the push threw it far off
    log, path = result.log, result.built.path
    # A second after the push, up to the stop: on the path within the contract's
    # tracking bound and commanded at v (the chord ran 0.3-0.4 mm off at zero).
    t = np.asarray(log.t)
    sbar = np.asarray(log.sbar_c).ravel()
    window = (t > push.at + 1.0) & (sbar < path.duration - 0.5)
    assert np.count_nonzero(window) > 100
    cross_track = TrackingSignals(log, path).cross_track[window]
    assert np.max(cross_track) < 0.3e-3
    assert np.min(np.asarray(log.speed_command).ravel()[window]) > 0.5 * path.speed
