"""EGM messages <-> Drake vectors: ``EgmStatusReceiver`` and ``EgmCommandSender``.

After Drake's ``IiwaStatusReceiver`` / ``IiwaCommandSender``: these systems only convert
(through :mod:`drake_pathfollow.egm.messages`, the one place with degrees and mm) and do
no I/O, so they are tested without a network. The UDP side is
:class:`drake_pathfollow.egm.udp_transport.EgmUdpTransport`.
"""

import math

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_pathfollow.control.joint_vectors import NUM_JOINTS, CheckJointVector
from drake_pathfollow.egm.messages import (
    EgmSensor,
    MakeEgmSensor,
    ParseEgmRobot,
)

# header.seqno and header.tm are uint32 on the wire and wrap.
_UINT32 = 2 ** 32


class _MessageRecord:
    """One message as the receiver's discrete state keeps it, read by name.

    The state holds the two newest distinct messages seen at a tick ("last" and the one
    before it, "previous"), each a vector [q (6), tm_ms, seqno, valid].
    """

    _TM_MS = NUM_JOINTS
    _SEQNO = NUM_JOINTS + 1
    _VALID = NUM_JOINTS + 2
    SIZE = NUM_JOINTS + 3

    def __init__(self, vector):
        self.vector = vector

    @classmethod
    def Make(cls, q, tm_ms, seqno, valid) -> "_MessageRecord":
        return cls(np.concatenate([np.asarray(q, float),
                                   [tm_ms, seqno, 1.0 if valid else 0.0]]))

    @property
    def q(self) -> np.ndarray:
        return self.vector[:NUM_JOINTS]

    @property
    def tm_ms(self) -> float:
        return self.vector[self._TM_MS]

    @property
    def seqno(self) -> int:
        return int(self.vector[self._SEQNO])

    @property
    def valid(self) -> bool:
        return bool(self.vector[self._VALID])

    def Holds(self, seqno) -> bool:
        """Whether this is a recorded message with header seqno ``seqno``."""
        return self.valid and seqno == self.seqno


def _Uint32Difference(newer, older) -> int:
    """newer - older on the uint32 circle, in [-2^31, 2^31)."""
    return (int(newer) - int(older) + _UINT32 // 2) % _UINT32 - _UINT32 // 2


class EgmStatusReceiver(LeafSystem):
    """The newest EgmRobot message as SI vectors.

    .. pydrake_system::

        name: EgmStatusReceiver
        input_ports:
        - egm_robot
        output_ports:
        - position_measured
        - velocity_measured
        - X_WE_reported
        - motors_on
        - mci_running
        - rapid_running
        - collision_free
        - utilization
        - seqno
        - robot_time
        - has_message

    ``egm_robot`` (abstract) is the newest decoded EgmRobot, or None before the first.
    ``position_measured`` (6, rad) is its feedback joints; ``X_WE_reported``
    (RigidTransform) the controller's own feedback TCP pose (``initial_X_WE`` when the
    message has none); ``motors_on``, ``mci_running`` (EGM motion running),
    ``rapid_running`` are 1.0 or 0.0, ``collision_free`` 0.0 while the message reports a
    collision (CollisionInfo), else 1.0; ``utilization`` is utilizationRate in percent (ABB's
    unit: above 100 the references ask more than the robot can do); ``seqno`` the header
    seqno; ``robot_time`` the header tm in s (the controller's clock); ``has_message``
    1.0 once a message has come. ``position_measured`` is passed on unchecked (NaN
    included): the EGM station's supervisor judges it.

    ``velocity_measured`` (6, rad/s): EGM feedback carries no joint speeds, so this is
    the difference of the two newest distinct messages' positions over the difference of
    their header tm (the controller's clock, not our receive times, which jitter). Every
    ``period`` the state records the input's message when its seqno is new; the output
    pairs the input with the newest recorded message when the input is newer still, so it
    is the same whenever it is evaluated within the tick. Zero until two messages came,
    and when their tm do not increase (no rate can be formed).

    Before the first message every output is the safe default, as Drake's receivers do:
    ``initial_positions`` (a parameter: :meth:`SetInitialPositions`), zero speed, flags,
    seqno and time 0.
    """

    def __init__(self, initial_positions, *, period: float = 0.004,
                 initial_X_WE: RigidTransform = RigidTransform()):
        super().__init__()
        q0 = CheckJointVector("initial_positions", initial_positions)
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        # A parameter, so SetInitialPositions can put the default where the robot is.
        self._initial_positions = self.DeclareNumericParameter(BasicVector(q0))
        self._initial_X_WE = RigidTransform(initial_X_WE)
        self._egm_robot = self.DeclareAbstractInputPort(
            "egm_robot", AbstractValue.Make(None))
        self._last = self.DeclareDiscreteState(
            _MessageRecord.Make(q0, 0, 0, False).vector)
        self._previous = self.DeclareDiscreteState(
            _MessageRecord.Make(q0, 0, 0, False).vector)
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=period, offset_sec=0.0,
                                                update=self._RecordNewMessage)
        # The message parsed once per message (every output reads it), not per output.
        self._status_cache = self.DeclareCacheEntry(
            "status", ValueProducer(allocate=AbstractValue.Make(None).Clone,
                                    calc=self._CalcStatus),
            {self._egm_robot.ticket()})
        n = NUM_JOINTS
        inputs = {self._status_cache.ticket(), self.all_parameters_ticket()}
        self._position = self.DeclareVectorOutputPort(
            "position_measured", n, self._CalcPosition, prerequisites_of_calc=inputs)
        self._velocity = self.DeclareVectorOutputPort(
            "velocity_measured", n, self._CalcVelocity,
            prerequisites_of_calc=inputs | {self.all_state_ticket()})
        self._X_WE_reported = self.DeclareAbstractOutputPort(
            "X_WE_reported", lambda: AbstractValue.Make(RigidTransform()),
            self._CalcX_WE_reported, prerequisites_of_calc=inputs)
        for name, field in (("motors_on", "motors_on"), ("mci_running", "mci_running"),
                            ("rapid_running", "rapid_running"),
                            ("collision_free", "collision_free"),
                            ("utilization", "utilization"), ("seqno", "seqno"),
                            ("robot_time", "tm_ms")):
            self.DeclareVectorOutputPort(
                name, 1, lambda context, output, field=field:
                output.SetAtIndex(0, self._Scalar(context, field)),
                prerequisites_of_calc=inputs)
        # The controller's planned joints, NaN where the message gives none
        # (RobotStatus.planned): the supervisor's second opinion on a reading it would
        # send the arm to.
        self.DeclareVectorOutputPort(
            "planned_reported", n, self._CalcPlanned, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort(
            "has_message", 1, lambda context, output: output.SetAtIndex(
                0, 0.0 if self._Status(context) is None else 1.0),
            prerequisites_of_calc=inputs)

    def get_egm_robot_input_port(self):
        return self._egm_robot

    def get_position_measured_output_port(self):
        return self._position

    def get_velocity_measured_output_port(self):
        return self._velocity

    def get_X_WE_reported_output_port(self):
        return self._X_WE_reported

    def SetInitialPositions(self, context, q) -> None:
        """The default ``position_measured`` (rad) until the first message, e.g. the
        position of a message read before the run (WaitForRobot)."""
        q = CheckJointVector("q", q)
        context.get_mutable_numeric_parameter(self._initial_positions).SetFromVector(q)

    def _Status(self, context):
        return self._status_cache.Eval(context)

    def _CalcStatus(self, context, abstract_value):
        # Unconnected counts as "no message yet", so a default context has the defaults.
        message = (self._egm_robot.Eval(context) if self._egm_robot.HasValue(context)
                   else None)
        # Unchecked: the supervisor judges the values (and names what is wrong).
        abstract_value.set_value(
            None if message is None
            else ParseEgmRobot(message, NUM_JOINTS, check_finite=False))

    def _Recorded(self, context, index) -> _MessageRecord:
        return _MessageRecord(context.get_discrete_state(index).get_value())

    def _RecordNewMessage(self, context, discrete_state):
        status = self._Status(context)
        last = self._Recorded(context, self._last)
        if status is None or last.Holds(status.seqno):
            return
        discrete_state.get_mutable_vector(self._previous).SetFromVector(last.vector)
        discrete_state.get_mutable_vector(self._last).SetFromVector(
            _MessageRecord.Make(status.position, status.tm_ms, status.seqno, True).vector)

    def _CalcPosition(self, context, output):
        status = self._Status(context)
        output.SetFromVector(
            context.get_numeric_parameter(self._initial_positions).get_value()
            if status is None else status.position)

    def _CalcPlanned(self, context, output):
        status = self._Status(context)
        output.SetFromVector(np.full(NUM_JOINTS, np.nan) if status is None
                             or status.planned is None else status.planned)

    def _CalcVelocity(self, context, output):
        status = self._Status(context)
        last = self._Recorded(context, self._last)
        previous = self._Recorded(context, self._previous)
        if status is not None and not last.Holds(status.seqno):
            # The input is newer than anything recorded: pair it with the newest record.
            newer = _MessageRecord.Make(status.position, status.tm_ms, status.seqno, True)
            older = last
        else:
            newer, older = last, previous
        velocity = np.zeros(NUM_JOINTS)
        if newer.valid and older.valid:
            dt_ms = _Uint32Difference(newer.tm_ms, older.tm_ms)
            if dt_ms > 0:
                velocity = (newer.q - older.q) / (1e-3 * dt_ms)
        output.SetFromVector(velocity)

    def _CalcX_WE_reported(self, context, output):
        status = self._Status(context)
        if status is None or status.p_WE is None:
            output.set_value(self._initial_X_WE)
            return
        w, x, y, z = status.quaternion_WE
        norm = np.linalg.norm(status.quaternion_WE)
        if not norm > 0:
            raise ValueError(f"EgmRobot seqno {status.seqno}: feedBack.cartesian.orient "
                             "is a zero quaternion")
        R_WE = RotationMatrix(Quaternion(np.array([w, x, y, z]) / norm))
        output.set_value(RigidTransform(R_WE, status.p_WE))

    def _Scalar(self, context, field) -> float:
        status = self._Status(context)
        if status is None:
            return 0.0
        if field == "tm_ms":
            return 1e-3 * status.tm_ms
        if field == "collision_free":
            return 0.0 if status.collision else 1.0
        return float(getattr(status, field))


class EgmCommandSender(LeafSystem):
    """Joint references as the EgmSensor correction the robot is sent.

    .. pydrake_system::

        name: EgmCommandSender
        input_ports:
        - position_reference
        - velocity_reference
        output_ports:
        - egm_sensor

    ``position_reference`` (6, rad) goes to ``planned.joints``, ``velocity_reference``
    (6, rad/s) to ``speedRef.joints`` (EGM.md: send both). The header's ``seqno`` is
    discrete state, incremented every ``period`` (one EGM cycle) and wrapping as the
    wire's uint32 (EgmDrivenLoop sends a copy with its own seqno, one more per answer
    sent, as ABB asks of a sensor); ``tm`` is the start of the cycle the context time is in, ms (the
    robot's time under EgmDrivenLoop). Non-finite references raise
    ValueError naming the joint: nothing that is not a number may reach the robot.
    """

    def __init__(self, *, period: float = 0.004, initial_seqno: int = 0):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        self._position = self.DeclareVectorInputPort("position_reference", NUM_JOINTS)
        self._velocity = self.DeclareVectorInputPort("velocity_reference", NUM_JOINTS)
        self._period = float(period)
        self._seqno = self.DeclareDiscreteState([float(int(initial_seqno) % _UINT32)])
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=period, offset_sec=0.0,
                                                update=self._IncrementSeqno)
        self._egm_sensor = self.DeclareAbstractOutputPort(
            "egm_sensor", lambda: AbstractValue.Make(EgmSensor()), self._CalcEgmSensor)

    def get_position_reference_input_port(self):
        return self._position

    def get_velocity_reference_input_port(self):
        return self._velocity

    def get_egm_sensor_output_port(self):
        return self._egm_sensor

    def _IncrementSeqno(self, context, discrete_state):
        seqno = context.get_discrete_state(self._seqno).GetAtIndex(0)
        discrete_state.get_mutable_vector(self._seqno).SetAtIndex(
            0, float((int(seqno) + 1) % _UINT32))

    def _CalcEgmSensor(self, context, output):
        position = self._position.Eval(context)
        velocity = self._velocity.Eval(context)
        for name, values in (("position_reference", position),
                             ("velocity_reference", velocity)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise ValueError(f"{name}[{bad[0]}] is not finite ({values[bad[0]]})")
        seqno = int(context.get_discrete_state(self._seqno).GetAtIndex(0))
        # The time of the robot cycle this answers (the loop evaluates it a fraction of
        # a cycle later).
        cycle = math.floor(context.get_time() / self._period + 1e-9)
        tm_ms = int(round(1e3 * cycle * self._period)) % _UINT32
        output.set_value(MakeEgmSensor(seqno=seqno, tm_ms=tm_ms, position=position,
                                       velocity=velocity))
