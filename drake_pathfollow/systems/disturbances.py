"""Disturbances injected into a simulated loop: measurement noise, an arm stall and pushes
on the tool (DisturbanceConfig; the comparison of benchmarks/compare.py runs every
controller through the first two)."""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem


class PoseNoise(LeafSystem):
    """Adds Gaussian noise to a measured pose: X_WE_noisy = (R(δθ) R_WE, p_WE + δp).

    .. pydrake_system::

        name: PoseNoise
        input_ports:
        - X_WE
        output_ports:
        - X_WE_noisy

    δp ~ N(0, position_std² I) and the rotation vector δθ ~ N(0, rotation_std² I) are
    drawn afresh for each control tick k = ⌊t / period⌋ from a generator seeded with
    (seed, k), so a run is reproducible. The noisy pose is sampled and held: a periodic
    update at ``offset`` within the period (after the station's measurement, before the
    control chain) stores it, and the output is that state. An output computed from the
    time instead would change at every plant step and make the projection and the
    controller compute again at each of their later evaluations within the tick.
    """

    def __init__(self, *, position_std: float, rotation_std: float, period: float,
                 seed: int = 0, offset: float = 0.0):
        super().__init__()
        for name, value in (("position_std", position_std), ("rotation_std", rotation_std)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"PoseNoise: {name} must be >= 0, got {value}")
        if not period > 0:
            raise ValueError(f"PoseNoise: period must be > 0, got {period}")
        self._position_std = float(position_std)
        self._rotation_std = float(rotation_std)
        self._period = float(period)
        self._seed = int(seed)
        self._X_WE_port = self.DeclareAbstractInputPort(
            "X_WE", AbstractValue.Make(RigidTransform()))
        self._sample_index = self.DeclareAbstractState(AbstractValue.Make(RigidTransform()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._Sample)
        self._noisy_port = self.DeclareStateOutputPort("X_WE_noisy", self._sample_index)

    def get_X_WE_input_port(self):
        return self._X_WE_port

    def get_X_WE_noisy_output_port(self):
        return self._noisy_port

    def Noise(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(δp, δθ) of the tick that ``time`` falls in."""
        tick = int(np.floor(time / self._period + 1e-9))
        rng = np.random.default_rng([self._seed, tick])
        return (rng.normal(0.0, self._position_std, 3) if self._position_std else np.zeros(3),
                rng.normal(0.0, self._rotation_std, 3) if self._rotation_std else np.zeros(3))

    def Noisy(self, X_WE: RigidTransform, time: float) -> RigidTransform:
        """X_WE with the noise of the tick that ``time`` falls in."""
        dp, dtheta = self.Noise(time)
        angle = float(np.linalg.norm(dtheta))
        R = X_WE.rotation()
        if angle > 0:
            R = RotationMatrix(AngleAxis(angle, dtheta / angle)) @ R
        return RigidTransform(R, X_WE.translation() + dp)

    def SetInitialPose(self, context, X_WE: RigidTransform) -> None:
        """The pose held until the first sample (e.g. the start pose)."""
        context.get_mutable_abstract_state(self._sample_index).set_value(X_WE)

    def _Sample(self, context, state):
        state.get_mutable_abstract_state(self._sample_index).set_value(
            self.Noisy(self._X_WE_port.Eval(context), context.get_time()))


class ArmStall(LeafSystem):
    """Between the diff IK and the station: from ``start`` for ``duration`` the arm is
    held where its last reference put it (the commands ignored), and ``hold`` tells the
    diff IK so, as the EGM watchdog does (its commands then follow the measurement, so
    the motion resumes from where the arm is, without a jump).

    .. pydrake_system::

        name: ArmStall
        input_ports:
        - position_command
        - velocity_command
        output_ports:
        - position_reference
        - velocity_reference
        - hold

    The reference to hold is latched by a periodic update every ``period`` at
    ``offset`` (after the diff IK's update), the last one before the stall.
    """

    def __init__(self, num_joints: int, *, start: float, duration: float, period: float,
                 offset: float = 0.0):
        super().__init__()
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"ArmStall: duration must be > 0, got {duration}")
        self._start = float(start)
        self._end = float(start) + float(duration)
        self._position_port = self.DeclareVectorInputPort("position_command", num_joints)
        self._velocity_port = self.DeclareVectorInputPort("velocity_command", num_joints)
        self._latched_index = self.DeclareDiscreteState(num_joints)
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._Latch)
        self.DeclareVectorOutputPort(
            "position_reference", num_joints, self._CalcPosition,
            prerequisites_of_calc={self.time_ticket(), self._position_port.ticket(),
                                   self.discrete_state_ticket(self._latched_index)})
        self.DeclareVectorOutputPort(
            "velocity_reference", num_joints, self._CalcVelocity,
            prerequisites_of_calc={self.time_ticket(), self._velocity_port.ticket()})
        self.DeclareVectorOutputPort(
            "hold", 1, lambda c, o: o.SetAtIndex(0, float(self.Stalled(c.get_time()))),
            prerequisites_of_calc={self.time_ticket()})

    def Stalled(self, time: float) -> bool:
        return self._start <= time < self._end

    def SetInitialPositions(self, context, q) -> None:
        context.SetDiscreteState(self._latched_index, np.asarray(q, dtype=float))

    def _Latch(self, context, discrete_state):
        if context.get_time() < self._start:
            discrete_state.set_value(self._latched_index, self._position_port.Eval(context))

    def _CalcPosition(self, context, output):
        if self.Stalled(context.get_time()):
            output.SetFromVector(context.get_discrete_state(self._latched_index).value())
        else:
            output.SetFromVector(self._position_port.Eval(context))

    def _CalcVelocity(self, context, output):
        if self.Stalled(context.get_time()):
            output.SetFromVector(np.zeros(output.size()))
        else:
            output.SetFromVector(self._velocity_port.Eval(context))


def PushForceW(force, frame: str, path=None, sbar_c: float | None = None) -> np.ndarray:
    """A push's ``force`` (N) in W: as it is for ``frame`` "world"; for "path", its x
    along the unit tangent at the foot point ``sbar_c`` of ``path``, z along the path's
    normal (made orthogonal to it), y = z × x."""
    force = np.asarray(force, dtype=float)
    if frame == "world":
        return force
    _, velocity, _, normal = path.PointFrame(sbar_c)
    x = velocity / np.linalg.norm(velocity)
    z = normal - (normal @ x) * x
    z /= np.linalg.norm(z)
    return force[0] * x + force[1] * np.cross(z, x) + force[2] * z


class ToolPush(LeafSystem):
    """Pushes on the tool: the force of each push acting from its start for its duration,
    on the TCP, expressed in W (the simulated station applies it to the tool body
    through the plant's applied spatial force input).

    .. pydrake_system::

        name: ToolPush
        input_ports:
        - desired_path
        - sbar_c
        output_ports:
        - F_E_W

    ``F_E_W`` (6) is the spatial force [τ; f] on the tool at E's origin, in W: no torque,
    the sum of the pushes acting at the context time (N). A push given in the path frame
    is expressed in the frame at the tool's foot point s̄_c (``sbar_c``, the projector's)
    while it acts: x the unit tangent, z the path's normal (made orthogonal to it),
    y = z × x. ``desired_path`` and ``sbar_c`` are read only then (world pushes leave
    them unread; they may stay unconnected).
    """

    def __init__(self, pushes):
        """``pushes``: (start s, duration s, force (3,) N, frame "world" or "path")."""
        super().__init__()
        self._pushes = []
        for index, (start, duration, force, frame) in enumerate(pushes):
            force = np.asarray(force, dtype=float)
            if not (np.isfinite(start) and np.isfinite(duration) and duration > 0
                    and force.shape == (3,) and np.all(np.isfinite(force))
                    and frame in ("world", "path")):
                raise ValueError(
                    f"ToolPush: push {index} must have a finite start, a duration > 0, 3 "
                    f"finite force components and frame world or path, got "
                    f"{(start, duration, force.tolist(), frame)}")
            self._pushes.append((float(start), float(start) + float(duration), force,
                                 frame))
        # The DesiredPath, as the projector takes it.
        self._path_port = self.DeclareAbstractInputPort(
            "desired_path", AbstractValue.Make(object()))
        self._sbar_port = self.DeclareVectorInputPort("sbar_c", 1)
        self._force_port = self.DeclareVectorOutputPort(
            "F_E_W", 6, self._CalcForce,
            prerequisites_of_calc={self.time_ticket(), self.all_input_ports_ticket()})

    def get_F_E_W_output_port(self):
        return self._force_port

    def Force(self, time: float, path=None, sbar_c: float | None = None) -> np.ndarray:
        """The force on the tool at ``time``, N in W (3,)."""
        total = np.zeros(3)
        for start, end, force, frame in self._pushes:
            if not start <= time < end:
                continue
            total += PushForceW(force, frame, path, sbar_c)
        return total

    def _CalcForce(self, context, output):
        time = context.get_time()
        path = sbar_c = None
        if any(frame == "path" and start <= time < end
               for start, end, _, frame in self._pushes):
            path = self._path_port.Eval(context)
            sbar_c = float(self._sbar_port.Eval(context)[0])
        output.SetFromVector(np.concatenate([np.zeros(3), self.Force(time, path, sbar_c)]))


def ServoPulsePeak(kp: float, kd: float, duration: float) -> float:
    """The largest x of x'' + kd x' + kp x = u, u = 1 on [0, duration] and 0 after, from
    rest: the peak deflection per unit M⁻¹ Jᵀ F of a joint under the simulated servo
    (inverse dynamics: ë + kd ė + kp e = M⁻¹ Jᵀ F, s²). Exact on its samples (the
    pulse's discretisation by the matrix exponential), 2000 of them over the pulse and
    as many over the five slowest time constants after it."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0], [-float(kp), -float(kd)]])
    B = np.array([0.0, 1.0])
    # The slowest decay of the free response, 1/s (kp, kd > 0: both roots stable).
    slowest = float(np.min(np.abs(np.linalg.eigvals(A).real)))

    def Steps(h: float, count: int, state: np.ndarray, forced: bool) -> tuple:
        # [A B; 0 0] h: its exponential holds e^{Ah} and ∫_0^h e^{Aτ} dτ B.
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2] = A * h, B * h
        E = expm(M)
        peak = 0.0
        for _ in range(count):
            state = E[:2, :2] @ state + (E[:2, 2] if forced else 0.0)
            peak = max(peak, state[0])
        return peak, state

    peak_in, state = Steps(float(duration) / 2000, 2000, np.zeros(2), True)
    peak_after, _ = Steps(5.0 / slowest / 2000, 2000, state, False)
    return max(peak_in, peak_after)


@dataclass(frozen=True)
class PushLoad:
    """What one push asks of the arm at one pose."""

    # Joint torques Jᵀ F that hold the force, N m (v order: joint_1..joint_6).
    torques: np.ndarray
    # The joints' effort limits, N m.
    effort_limits: np.ndarray
    # The TCP's peak deflection under the servo, m: |J M⁻¹ Jᵀ F| · ServoPulsePeak.
    excursion: float

    @property
    def ratio(self) -> float:
        """max_i |τ_i| / effort_i: above 1 the servo cannot hold the push."""
        return float(np.max(np.abs(self.torques) / self.effort_limits))

    @property
    def joint(self) -> int:
        """Index (from 0) of the joint loaded the most against its limit."""
        return int(np.argmax(np.abs(self.torques) / self.effort_limits))


def PushLoadAt(plant, frame_E, q, F_W, *, pulse_peak: float | None = None,
               context=None) -> PushLoad:
    """The load of the force ``F_W`` (N, in W) on the TCP of ``plant``'s arm at joint
    positions ``q``: the torques Jᵀ F its joints must resist, and the TCP's predicted
    deflection J M⁻¹ Jᵀ F · ``pulse_peak`` (ServoPulsePeak of the servo and the push's
    duration: the prediction the push's test checks against the dynamic station; None:
    the excursion is not computed, NaN). ``context``: a context of ``plant`` to use (its
    positions are set), else a new one."""
    context = context or plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(q, dtype=float))
    J = plant.CalcJacobianTranslationalVelocity(
        context, JacobianWrtVariable.kV, frame_E, [0.0, 0.0, 0.0], plant.world_frame(),
        plant.world_frame())
    F_W = np.asarray(F_W, dtype=float)
    torques = J.T @ F_W
    effort = np.full(plant.num_velocities(), np.inf)
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        if actuator.effort_limit() > 0:
            effort[actuator.joint().velocity_start()] = actuator.effort_limit()
    excursion = float("nan")
    if pulse_peak is not None:
        deflection = J @ np.linalg.solve(plant.CalcMassMatrix(context), torques)
        excursion = float(np.linalg.norm(deflection)) * float(pulse_peak)
    return PushLoad(torques=torques, effort_limits=effort, excursion=excursion)
