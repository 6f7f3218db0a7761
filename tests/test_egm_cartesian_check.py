"""The robot's own TCP pose (feedBack.cartesian) against the model's, at the first
message: an independent robot side reported a pose 1.2 m off the model's tool point
for a whole run and nothing said it. The PC commands joints, so the path is followed
with the model's TCP; a controller whose \\Tool or \\WObj is another is warned of."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_pathfollow.egm.messages import MakeEgmRobot, ParseEgmRobot
from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
from drake_pathfollow.station.egm_station_handle import (
    CARTESIAN_ANGLE_TOLERANCE, CARTESIAN_POSITION_TOLERANCE)
from drake_pathfollow.station.make_station import MakeStation

Q = np.radians([10.0, 20.0, 15.0, -5.0, 40.0, 30.0])


@pytest.fixture(scope="module")
def handle():
    scenario = ScenarioReplace(LoadScenario(data="{}"), station=dataclasses.replace(
        EgmStation(), listen_host="127.0.0.1", listen_port=0,
        controller_host="127.0.0.1"))
    handle = MakeStation(scenario)
    yield handle
    handle.Close()


def _ModelPose(handle, q) -> RigidTransform:
    tcp = handle.diagram.GetSubsystemByName("tcp_pose")
    context = tcp.CreateDefaultContext()
    tcp.GetInputPort("position").FixValue(context, q)
    return tcp.GetOutputPort("X_WE").Eval(context)


def _Status(X_WE: RigidTransform):
    quaternion = X_WE.rotation().ToQuaternion()
    return ParseEgmRobot(MakeEgmRobot(
        seqno=0, tm_ms=0, position=Q, p_WE=X_WE.translation(),
        quaternion_WE=[quaternion.w(), quaternion.x(), quaternion.y(), quaternion.z()]))


@pytest.mark.parametrize("offset_m, turn_rad, warned", [
    (0.0, 0.0, False),
    # Within a tool measured to a few mm and 1 deg: no word.
    (0.8 * CARTESIAN_POSITION_TOLERANCE, 0.8 * CARTESIAN_ANGLE_TOLERANCE, False),
    (1.2, 0.0, True),  # another \WObj
    (0.0, np.radians(5.0), True),  # another tool orientation
])
def test_a_tcp_pose_the_model_disagrees_with_is_warned_of(handle, offset_m, turn_rad,
                                                         warned):
    X_WE = _ModelPose(handle, Q)
    reported = RigidTransform(
        X_WE.rotation().multiply(RollPitchYaw(turn_rad, 0.0, 0.0).ToRotationMatrix()),
        X_WE.translation() + [offset_m, 0.0, 0.0])
    text = handle._CartesianDisagreement(_Status(reported))
    assert (text is not None) == warned, text
    if warned:
        assert text.startswith("warning: the robot's own TCP pose (feedBack.cartesian) is")
        assert f"{offset_m * 1e3:.1f} mm and {np.degrees(turn_rad):.1f} deg" in text
        assert "\\Tool or \\WObj" in text


def test_no_pose_in_the_message_is_not_judged(handle):
    assert handle._CartesianDisagreement(ParseEgmRobot(MakeEgmRobot(
        seqno=0, tm_ms=0, position=Q))) is None
