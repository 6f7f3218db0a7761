"""The fake controller: the ABB controller side of an EGM joint session, one cycle at a
time (:meth:`FakeController.step`) or in real time (:meth:`FakeController.run`).

Every EGM cycle (``period``, 4 ms; ``cycle``, 4.032 ms, for a real controller's) the
controller

1. drains every EgmSensor datagram waiting on its socket (non-blocking) and keeps the
   newest valid one by ``header.seqno``; each rejected datagram is counted by reason
   (oversized, undecodable, wrong message type, invalid content, out of order);
2. samples the joint references: the newest correction, kept (speed reference too)
   until a newer one arrives, as a controller keeps the last speed until its comm
   timeout; before the first one, its own position at zero speed (the robot holds).
   Corrections are accepted from any sender (the PC answers from its EGM port). A
   correction with planned joints and no speed reference is accepted as position only
   (zero speed feed-forward), as ABB's controller does and abb-robot-client sends;
3. clamps them with :class:`~drake_pathfollow.egm.egm_lag.JointLimitEnforcer` and
   delays and lags them with :class:`~drake_pathfollow.egm.egm_lag.EgmLagModel`,
   exactly as the simulated station does (the same code, called the same way). The arm
   is kinematic: the measured joints are the lagged command;
4. sends one EgmRobot (feedback joints and the TCP pose from FK of the robot and tool
   model) through the simulated network
   (:class:`~drake_pathfollow.egm.fake_controller.network.SimulatedNetwork`), with the
   configured faults
   (:class:`~drake_pathfollow.egm.fake_controller.faults.InjectedFaults`).

When no correction has been accepted for ``comm_timeout`` since the last one, the
controller ends the session as ABB's ``\\CommTimeout`` does: it stops sending and
:meth:`FakeController.step` returns False. Before the first correction it waits for the
PC for ``wait_for_pc`` instead (counted from the start), as a RAPID program that starts
EGM and retries the session keeps offering it to a PC that is not listening yet; with
``wait_for_pc`` None the comm timeout counts from the start.

Cycles run on absolute deadlines t_k = t_0 + k T of ``time.monotonic()``, so the rate
does not drift; a cycle that is late by more than a period skips the missed deadlines
(a controller does not send a burst to catch up) and counts them. Each cycle runs at its
deadline's time, as a controller's cycle counter is its clock: ``header.tm`` is
round(1000 k T) ms (T the ``cycle``: at 4.032 ms it steps 4, 4, ..., 5 ms as ABB's),
so it advances by T per cycle, by a multiple of T across skipped deadlines, and the seqno
by one per message. A session ended by ``duration`` has
``generated + missed_deadlines`` equal to its number of deadlines.
"""

import socket
import threading
import time

import numpy as np
from google.protobuf.message import DecodeError

from drake_pathfollow.control.joint_vectors import NUM_JOINTS
from drake_pathfollow.egm.egm_lag import DelayCycles, EgmLagModel, JointLimitEnforcer
from drake_pathfollow.egm.fake_controller.config import (
    SEQNO_MODULUS,
    TIME_TOLERANCE,
    FakeControllerConfig,
)
from drake_pathfollow.egm.fake_controller.cycle_log import CycleLog
from drake_pathfollow.egm.fake_controller.faults import InjectedFaults
from drake_pathfollow.egm.fake_controller.network import (
    ReceiveWaiting,
    SimulatedNetwork,
)
from drake_pathfollow.egm.fake_controller.summary import FakeControllerSummary
from drake_pathfollow.egm.messages import (
    EgmSensor,
    MakeEgmRobot,
    ParseEgmSensor,
    egm_pb2,
)
from drake_pathfollow.models import (
    ArmLimits,
    HomePositions,
    MakeRobotPlant,
    TcpFrame,
)



# A run of missed deadlines this long (cycles: 40 ms at 4 ms) is said as it happens (a
# new user's README example failed 4 times in 5 on a loaded machine, the stalls only in
# the summary's counters); at most this many lines.
STALL_SAID_CYCLES = 10
STALL_LINES = 5

class FakeController:
    """The ABB controller side of an EGM joint session, one :meth:`step` per cycle.

    Use :meth:`run` for real time, or call :meth:`step` with increasing ``now`` values
    (s, on any clock whose origin is the first call) to drive it cycle by cycle.
    """

    def __init__(self, config: FakeControllerConfig):
        self.config = config
        self.plant = MakeRobotPlant(config.robot)
        # The robot is the model instance that owns the joints (the tool has none).
        self.limits = ArmLimits(self.plant)
        self._plant_context = self.plant.CreateDefaultContext()
        self._frame_E = TcpFrame(self.plant)
        q0 = (HomePositions(config.robot) if config.initial_positions is None
              else np.asarray(config.initial_positions, dtype=float).reshape(-1))
        for i, value in enumerate(q0):
            lower, upper = self.limits.position_lower[i], self.limits.position_upper[i]
            if not lower <= value <= upper:
                raise ValueError(
                    f"initial_positions[{i}] = {value} rad is outside the joint limits "
                    f"[{lower}, {upper}] of {config.robot}")
        self.initial_positions = q0.copy()
        self.enforcer = JointLimitEnforcer(self.limits.position_lower,
                                           self.limits.position_upper,
                                           self.limits.velocity)
        # The delay is whole cycles of the \SampleRate (period), each as long as the
        # controller's real cycle.
        self._cycle = config.cycle_time
        self.lag = EgmLagModel(NUM_JOINTS, self._cycle,
                               DelayCycles(config.delay, config.period) * self._cycle,
                               config.time_constant)
        self.lag.reset(q0)
        # Joints measured at the last cycle (kinematic arm: the lagged command).
        self.position = q0.copy()
        self.velocity = np.zeros(NUM_JOINTS)
        # The last clamped position reference, for the enforcer's step limit.
        self._previous_reference = q0.copy()
        # The newest accepted correction (q_ref, v_ref), its seqno and arrival time.
        self.reference = None
        self._last_sensor_seqno = None
        self._last_correction_time = None
        self._start_time = None
        self._next_seqno = 0
        self.active = True
        self.summary = FakeControllerSummary()
        self.udp_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp_socket.bind((config.bind_host, config.bind_port))
        self.udp_socket.setblocking(False)
        self._address = self.udp_socket.getsockname()
        self.faults = InjectedFaults(config, self.summary)
        # Resolved once: a name lookup per datagram would cost more than the cycle.
        self._target = (socket.gethostbyname(config.target_host), config.target_port)
        self.network = SimulatedNetwork(config, self.summary, self.udp_socket,
                                        self._target)
        self._log = None if config.log_csv is None else CycleLog(config.log_csv)

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the controller sends from and receives on."""
        return self._address

    @property
    def second_address(self) -> tuple[str, int] | None:
        """(host, port) the second sender sends from (None: no second sender)."""
        return self.faults.second_address

    @property
    def second_socket(self):
        """The second sender's socket (None: no second sender)."""
        return self.faults.second_socket

    def close(self) -> None:
        self.udp_socket.close()
        self.faults.close()
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- one cycle ----------------------------------------------------------------

    def step(self, now: float) -> bool:
        """One EGM cycle at ``now`` (s): drain, apply, send. Returns False once the
        session has ended (comm timeout, or no correction within ``wait_for_pc``);
        then it neither moves nor sends."""
        if not self.active:
            return False
        if self._start_time is None:
            self._start_time = now
            self.faults.Started(now)
        elapsed = now - self._start_time
        applied = self._Drain(now)
        self.faults.DrainSecondSocket()
        end_reason = self._TimedOut(now)
        if end_reason is not None:
            self.active = False
            self.summary.end_reason = end_reason
            return False
        if self.reference is None:
            # Nothing commanded yet: hold where the arm is.
            q_ref, v_ref = self.position.copy(), np.zeros(NUM_JOINTS)
        else:
            q_ref, v_ref = self.reference
        clamped = self.enforcer.clamp(q_ref, v_ref, q_previous=self._previous_reference,
                                      period=self._cycle)
        if clamped.any_clamped:
            self.summary.clamped_cycles += 1
        utilization = self._Utilization(q_ref, v_ref)
        self._previous_reference = clamped.position
        self.position, self.velocity = self.lag.step(clamped.position, clamped.velocity)
        first_message = self.summary.generated == 0
        message, p_WE = self._BuildEgmRobot(elapsed, utilization, now)
        if self._log is not None:
            self._log.Write(now, elapsed, self.position, q_ref, message.header.seqno,
                            applied, v_ref, p_WE)
        datagram = message.SerializeToString()
        self.faults.SendSecondCopies(datagram, self._target, first_message, now)
        if not self.faults.Silenced(now):
            self.network.Send(datagram, now)
        self.network.Flush(now)
        return True

    def _TimedOut(self, now: float) -> str | None:
        """The end reason if no correction came in time at ``now``, else None."""
        config = self.config
        if self._last_correction_time is not None:
            if now - self._last_correction_time >= config.comm_timeout:
                return "comm_timeout"
            return None
        if config.wait_for_pc is None:
            return ("comm_timeout" if now - self._start_time >= config.comm_timeout
                    else None)
        # With the tolerance of the fault times: the wait ends at the cycle due at
        # wait_for_pc, though 375 x 0.004 s is a hair under 1.5 s.
        if now - self._start_time >= config.wait_for_pc - TIME_TOLERANCE:
            return "no_pc"
        return None

    def _Utilization(self, q_ref, v_ref) -> float:
        # What the PC asks for, before clamping, as a share of the joint speed limit: the
        # speed reference, or the speed the position step implies. Above 100 % the
        # references ask more than the robot can do (ABB's utilizationRate).
        step_speed = np.abs(q_ref - self._previous_reference) / self._cycle
        asked = np.maximum(np.abs(v_ref), step_speed)
        return float(100.0 * np.max(asked / self.limits.velocity))

    def _Drain(self, now: float) -> bool:
        """Reads every waiting datagram; True when a new correction was applied."""
        newest = None
        for data in ReceiveWaiting(self.udp_socket, self.config.max_datagram_bytes + 1):
            self.summary.received += 1
            command = self._Decode(data)
            if command is None:
                continue
            if newest is not None:
                self.summary.superseded += 1
            newest = command
            self._last_sensor_seqno = command.seqno
        if newest is None:
            return False
        # A position-only correction parses with zero velocity: no feed-forward.
        self.reference = (newest.position, newest.velocity)
        self._last_correction_time = now
        self.faults.CorrectionAccepted(now)
        self.summary.applied += 1
        if not newest.has_speed_reference:
            self.summary.position_only += 1
        return True

    def _Decode(self, data: bytes):
        reject = self.summary.rejected
        if len(data) > self.config.max_datagram_bytes:
            reject["oversized"] += 1
            return None
        message = EgmSensor()
        try:
            message.ParseFromString(data)
        except DecodeError:
            reject["undecodable"] += 1
            return None
        if message.header.mtype != egm_pb2.EgmHeader.MSGTYPE_CORRECTION:
            reject["wrong_type"] += 1
            return None
        try:
            command = ParseEgmSensor(message, NUM_JOINTS)
        except ValueError:
            reject["invalid"] += 1
            return None
        if self._last_sensor_seqno is not None and command.seqno <= self._last_sensor_seqno:
            reject["out_of_order"] += 1
            return None
        return command

    def _BuildEgmRobot(self, elapsed: float, utilization: float, now: float):
        """The cycle's EgmRobot and the arm's TCP position p_WE (m)."""
        # The pose is the true arm's: feedback faults are on one joint's value, and FK
        # of a NaN or 1e9 deg joint would be no pose at all.
        self.plant.SetPositions(self._plant_context, self.position)
        X_WE = self._frame_E.CalcPoseInWorld(self._plant_context)
        quaternion = X_WE.rotation().ToQuaternion()
        seqno = self.faults.ReportedSeqno(self._next_seqno % SEQNO_MODULUS, now)
        self._next_seqno += 1
        message = MakeEgmRobot(
            seqno=seqno, tm_ms=round(1000.0 * elapsed),
            position=self.faults.ReportedPositions(self.position, now),
            p_WE=X_WE.translation(),
            quaternion_WE=[quaternion.w(), quaternion.x(), quaternion.y(), quaternion.z()],
            motors_on=not self.config.motors_off, mci_running=True, rapid_running=True,
            utilization=utilization)
        self.summary.last_seqno = seqno
        self.summary.generated += 1
        return message, X_WE.translation()

    def Finish(self, reason: str) -> FakeControllerSummary:
        """Ends the session (the reason is kept unless a timeout ended it first)."""
        self.active = False
        if self.summary.end_reason is None:
            self.summary.end_reason = reason
        self.summary.in_flight_at_end = self.network.Held()
        if self._log is not None:
            self._log.Flush()
        return self.summary

    # --- real time ----------------------------------------------------------------

    def run(self, stop_event: threading.Event | None = None,
            on_stall=None) -> FakeControllerSummary:
        """Cycles on absolute deadlines until ``stop_event`` is set, ``duration`` has
        passed, or the comm timeout (or the wait for the first correction) ends the
        session; returns the summary. ``on_stall(text)``: told when this process missed
        STALL_SAID_CYCLES deadlines or more in a row (a loaded machine starving it: the
        PC sees a silence, and may stop for it), at most STALL_LINES times."""
        period = self._cycle
        start = time.monotonic()
        cycle = 0
        stalls = 0
        reason = "stopped"

        def AfterDuration(cycle: int) -> bool:
            return self.config.duration is not None and (
                cycle * period >= self.config.duration - TIME_TOLERANCE)

        while True:
            deadline = start + cycle * period
            if AfterDuration(cycle):
                reason = "duration"
                break
            # Sleep (is_set never takes a lock, so a signal handler may set the event)
            # until the deadline, sending delayed datagrams when they fall due.
            while True:
                if stop_event is not None and stop_event.is_set():
                    break
                now = time.monotonic()
                self.network.Flush(now)
                if now >= deadline:
                    break
                release = self.network.NextRelease()
                wake = deadline if release is None else min(deadline, release)
                time.sleep(max(0.0, wake - now))
            if stop_event is not None and stop_event.is_set():
                break
            # The cycle runs at its deadline's time however late it woke: the cycle
            # counter is the controller's clock (header.tm = k T exactly).
            if not self.step(deadline):
                break
            cycle += 1
            late = int((time.monotonic() - start) / period) + 1 - cycle
            # Only deadlines inside the duration were missed; the ones after it were
            # never due, so generated + missed_deadlines counts the duration's deadlines.
            missed = 0
            while late > 0 and not AfterDuration(cycle):
                self.summary.missed_deadlines += 1
                cycle += 1
                late -= 1
                missed += 1
            if on_stall is not None and missed >= STALL_SAID_CYCLES:
                stalls += 1
                if stalls <= STALL_LINES:
                    on_stall(f"this process stalled {1e3 * missed * period:.0f} ms at "
                             f"t = {(cycle - missed) * period:.3f} s ({missed} deadlines "
                             "missed, not sent): the PC sees a silence of the robot, "
                             "which the machine's load made, not the protocol"
                             + ("; further stalls are counted in the summary only"
                                if stalls == STALL_LINES else ""))
        return self.Finish(reason)
