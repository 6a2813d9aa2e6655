"""The nominal model of a throw: parameters -> where the ball comes down, from the robot's and the ball's physics.

Everything comes from the simulator's :class:`~beerpong_core.task.Task` (the
policy, the kinematic chain, the holder and its release rule, gravity, the
control step, the table and the cup) and from two coefficients of the bounce
that :class:`~.physics_flight.BounceCoefficients` estimates from the
learner's own rollouts.  Nothing is simulated: no dynamics, no contact
solver, no imagined rollout through the true dynamics.

The chain, for a batch of parameter vectors ``theta`` (m, n_params):

1. **Desired motion.**  The DMP is linear in its goals and weights for a
   fixed start, so the desired joint angles, velocities and accelerations on
   the control grid are ``c + theta M`` (:class:`DesiredMotion`, built once
   from ``Task.policy.trajectory`` of the zero vector and the unit vectors).
2. **Release.**  The holder's positions and opening on the grid by forward
   kinematics (:mod:`.physics_kinematics`); the holder's acceleration by the
   second difference at the control step (at rest before ``t = 0``), the
   release margin of the task's rule (:class:`~beerpong_core.task.Holder`),
   and the first step at which it reaches the threshold.  The robot releases
   on its grid, which makes the outcome a step function of ``theta``; the
   model takes the crossing between the two steps by linear interpolation,
   ``tau``, and releases at ``(tau + release_delay) h``, with the state there
   by cubic Hermite interpolation of the desired motion: continuous and
   piecewise smooth in ``theta``, so SQP can use its slope.  The grid's step
   comes on average half a step after the crossing, but the robot's motion
   lags its desired motion a little and its margin crosses earlier:
   measured on the initial throws of seeds 0-39 (cup 2.8 m), the release came
   0.07 ms after the model's with ``release_delay = 0`` (the learner's
   default) and 0.57 ms before it with 0.5; the rim crossing's median error
   was 1.4 and 1.7 mm.
3. **Release state.**  The holder's position, velocity and angular velocity
   there (the geometric Jacobian): the ball leaves with them.
4. **Flight** to the table's plane (``table_height + ball_radius``):
   the first contact's ``y`` and time.
5. **Bounce** (:func:`~.physics_flight.bounce`) with the estimated ``(e, mu)``.
6. **Flight on**: where it comes down through the rim plane (the cup's
   position plus the rim height: the same target OSP's GP learns,
   :func:`~.osp_targets.rim_crossing`), and when it comes back down to the
   table's plane (the second-bounce time).  A flight whose apex stays below
   the rim plane counts at the ``y`` of its apex (continuous where the apex
   touches the plane).

Besides, what the constraints need: the release margin's slope at the
crossing and how far every earlier peak of the margin stays below the
threshold (a plan near a graze would release elsewhere on the robot), and
how far the desired motion leaves the chain's position and speed limits.

Gradients (:meth:`NominalModel.predict_with_jacobian`) are forward
differences, evaluated in one batch with the parameter vector: the release
scan once, each perturbed row's margins only at the steps the prediction
depends on; the limits' excesses are piecewise affine in ``theta`` and get
their exact gradient.  ``tests`` check them all against central differences.
Cost on this project's 2-core machine: ~2 ms a prediction, 2.5-7 ms with
the Jacobian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from beerpong_core.dmp import DMPPolicy
from beerpong_core.task import Task

from .physics_flight import BounceCoefficients, bounce, descent_time
from .physics_kinematics import HolderKinematics

__all__ = ["DesiredMotion", "NominalModel", "ThrowPrediction", "OUTPUTS"]

#: The scalar outputs of a :class:`ThrowPrediction` that have a Jacobian.
OUTPUTS = ("rim_y", "first_y", "second_time", "release_time", "slope", "clearance", "limit_excess", "speed_excess")

#: What "no earlier peak" counts as in ``clearance`` (m/s^2): the threshold plus this.
NO_PEAK = 10.0


@dataclass(frozen=True)
class DesiredMotion:
    """The desired joint motion as an affine function of the parameters, on the control grid."""

    dt: float
    offset: np.ndarray  # (3, n_t, k): q, qd, qdd of the zero parameter vector
    gain: np.ndarray  # (3, n_params, n_t, k): their change per unit of each parameter

    @classmethod
    def of_policy(cls, policy: DMPPolicy, dt: float, duration: float) -> DesiredMotion:
        """The desired motion of ``policy`` at the control step ``dt`` (s) from 0 to ``duration`` (s)."""
        n = policy.n_params

        def traj(theta: np.ndarray) -> np.ndarray:
            _, q, qd, qdd = policy.trajectory(theta, dt, duration)
            return np.stack([q, qd, qdd])  # (3, n_t, k)

        offset = traj(np.zeros(n))
        gain = np.stack([traj(e) - offset for e in np.eye(n)], axis=1)  # (3, n_params, n_t, k)
        return cls(dt, offset, gain)

    @property
    def n_steps(self) -> int:
        return self.offset.shape[1]

    def window(self, theta: np.ndarray, stop: int) -> np.ndarray:
        """(3, m, stop, k): q, qd, qdd of ``theta`` (m, n_params) at the first ``stop`` grid steps."""
        return self.offset[:, None, :stop] + np.einsum("mp,sptk->smtk", theta, self.gain[:, :, :stop])

    def at(self, theta: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """(3, m, k): q, qd, qdd of each row of ``theta`` (m, n_params) at its grid step ``steps`` (m,)."""
        steps = np.clip(steps, 0, self.n_steps - 1)
        return self.offset[:, steps] + np.einsum("mp,smpk->smk", theta, self.gain[:, :, steps].transpose(0, 2, 1, 3))


@dataclass(frozen=True)
class ThrowPrediction:
    """The nominal model's prediction for m parameter vectors (every array has m rows)."""

    released: np.ndarray  # (m,) bool: the rule releases the ball within the episode
    release_time: np.ndarray  # (m,) s
    release_position: np.ndarray  # (m, 3)
    release_velocity: np.ndarray  # (m, 3)
    release_spin: np.ndarray  # (m, 3) rad/s
    first_y: np.ndarray  # (m,) y where the flight comes down to the table's plane
    first_time: np.ndarray  # (m,) s
    bounce_velocity: np.ndarray  # (m, 3) after the first bounce
    rim_y: np.ndarray  # (m,) y where the flight after the first bounce comes down through the rim plane
    second_time: np.ndarray  # (m,) s: when it comes back down to the table's plane
    slope: np.ndarray  # (m,) m/s^3: the release margin's rise per second at the crossing
    clearance: np.ndarray  # (m,) m/s^2: threshold minus the highest earlier peak of the margin
    limit_excess: np.ndarray  # (m,) rad: how far the desired positions leave the limits (<= 0: inside)
    speed_excess: np.ndarray  # (m,) rad/s: how far the desired speeds exceed the limits (<= 0: within)

    def row(self, i: int) -> dict[str, float]:
        """The scalar outputs of row ``i``."""
        return {k: float(getattr(self, k)[i]) for k in OUTPUTS}


class NominalModel:
    """The nominal model (see the module docstring) of a task that :attr:`~beerpong_core.task.Task.knows_robot`."""

    def __init__(self, task: Task, coefficients: BounceCoefficients, release_delay: float = 0.0,
                 inertia_factor: float = 2.0 / 3.0, horizon: float = 0.5, fd_step: float = 1e-6) -> None:
        robot, holder, policy = task.robot, task.holder, task.policy
        if robot is None or holder is None or policy is None or task.gravity is None or task.control_step is None:
            raise ValueError("the task does not describe the robot (robot, holder, policy, gravity, control_step)")
        if task.table_height is None or task.ball_radius is None:
            raise ValueError("the task does not give the table's height and the ball's radius")
        self.task = task
        self.coefficients = coefficients
        self.release_delay = float(release_delay)
        self.inertia_factor = float(inertia_factor)
        self.fd_step = float(fd_step)
        self.kinematics = HolderKinematics(robot, holder)
        self.motion = DesiredMotion.of_policy(policy, task.control_step, float(task.episode_length or 2.0))
        self.dt = self.motion.dt
        self.gravity = np.asarray(task.gravity, dtype=float)  # (3,)
        if not (np.allclose(self.gravity[:2], 0.0) and self.gravity[2] < 0):
            raise ValueError(f"the nominal model needs gravity along -z (the task's z is up), got {task.gravity}")
        self.g = float(-self.gravity[2])
        self.horizon_steps = max(4, round(horizon / self.dt))
        self.radius = float(task.ball_radius)
        self.table_plane = float(task.table_height) + self.radius
        self.lower = None if robot.lower is None else np.asarray(robot.lower)
        self.upper = None if robot.upper is None else np.asarray(robot.upper)
        self.speed_limits = None if robot.velocity_limits is None else np.asarray(robot.velocity_limits)
        self.threshold = holder.release_threshold
        self.directional = holder.release_rule == "directional"

    # -------------------------------------------------------------- release
    def _margins_at(self, theta: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """(m, len(steps)) the release margin of each row of ``theta`` (m, n_params) at the grid ``steps``.

        The margin at step ``k`` needs the holder's positions at ``k - 1, k, k + 1`` (at rest before ``t = 0``)
        and its opening at ``k``.
        """
        steps = np.asarray(steps, dtype=int)
        around = np.stack([np.maximum(steps - 1, 0), steps, np.minimum(steps + 1, self.motion.n_steps - 1)])  # (3, s)
        uniq, inverse = np.unique(around, return_inverse=True)
        inverse = inverse.reshape(around.shape)
        q = self.motion.offset[0, uniq] + np.einsum("mp,ptk->mtk", theta, self.motion.gain[0][:, uniq])
        hm = self.kinematics.motion(q)
        p = hm.position  # (m, u, 3)
        acc = (p[:, inverse[2]] - 2.0 * p[:, inverse[1]] + p[:, inverse[0]]) / self.dt**2  # (m, s, 3)
        rel = self.gravity - acc
        if self.directional:
            return np.einsum("msj,msj->ms", rel, hm.opening[:, inverse[1]])
        return np.linalg.norm(rel, axis=-1)

    def _scan(self, theta: np.ndarray, stop: int | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        """(m,) the first grid step at which each row's margin reaches the threshold (-1: never), and each row's
        margins up to it (the whole episode's without a release)."""
        n_rows = theta.shape[0]
        first = np.full(n_rows, -1)
        margins: list[np.ndarray] = [np.empty(0)] * n_rows
        todo = np.arange(n_rows)
        last = self.motion.n_steps - 1  # the last step with a next one
        stop = self.horizon_steps if stop is None else stop
        while todo.size:
            stop = min(stop, last)
            margin = self._margins_at(theta[todo], np.arange(stop))  # (len(todo), stop)
            hit = margin >= self.threshold
            found = np.asarray(hit.any(axis=1), dtype=bool)
            for i, row in enumerate(todo):
                k = int(np.argmax(hit[i])) if found[i] else -1
                first[row] = k
                margins[row] = margin[i, : k + 1] if k >= 0 else margin[i]
            todo = todo[~found]
            if stop >= last:
                break
            stop = 2 * stop + 8
        return first, margins

    @staticmethod
    def _peak(margin: np.ndarray, k: int) -> int:
        """The step of the highest margin before the monotone rise that ends in the crossing at ``k`` (-1: none)."""
        j = k - 1
        while j > 0 and margin[j - 1] < margin[j]:
            j -= 1
        return int(np.argmax(margin[:j])) if j > 0 else -1

    # -------------------------------------------------------------- predict
    def predict(self, theta: np.ndarray, rim_z: float) -> ThrowPrediction:
        """The :class:`ThrowPrediction` of ``theta`` (m, n_params) for a rim plane at height ``rim_z`` (m)."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        first, margins = self._scan(theta)
        n_rows = theta.shape[0]
        before, at, peak = np.zeros(n_rows), np.zeros(n_rows), np.full(n_rows, -np.inf)
        for i in range(n_rows):
            k, m = int(first[i]), margins[i]
            if k > 0:
                before[i], at[i] = m[k - 1], m[k]
                j = self._peak(m, k)
                if j >= 0:
                    peak[i] = m[j]
            elif k < 0:
                first[i] = len(m)  # never released: the end of the episode
        return self._finish(theta, first, before, at, peak, rim_z)

    def _finish(self, theta: np.ndarray, first: np.ndarray, before: np.ndarray, at: np.ndarray, peak: np.ndarray,
                rim_z: float, limits: tuple[np.ndarray, np.ndarray] | None = None) -> ThrowPrediction:
        """The prediction from each row's crossing step ``first`` (m,), its margins at ``first - 1`` and ``first``
        and the highest earlier peak (-inf: none); a row with ``first`` at the episode's end was never released.
        ``limits``: the limits' excesses (m,) each, if known."""
        thr = self.threshold
        released = first < self.motion.n_steps - 1
        crossing = (first > 0) & released
        rise = np.where(crossing, at - before, 1.0)
        tau = np.where(crossing, first - 1 + (thr - before) / rise, first.astype(float))
        slope = np.where(crossing, rise / self.dt, 0.0)
        clearance = np.where(np.isfinite(peak), thr - peak, NO_PEAK)
        t_rel = (tau + self.release_delay) * self.dt
        state = self._state_at(theta, t_rel)
        hm = self.kinematics.motion(state[0], state[1])
        p0, v0, w0 = hm.position, hm.velocity, hm.angular_velocity  # (m, 3) each
        # flight to the table's plane, bounce, flight on
        g, grav = self.g, self.gravity
        dt1 = descent_time(p0[:, 2], v0[:, 2], self.table_plane, g)  # (m,)
        first_y = p0[:, 1] + v0[:, 1] * dt1
        v_in = v0 + dt1[:, None] * grav
        c = self.coefficients
        v_out, _ = bounce(v_in, w0, c.restitution, c.friction, self.radius, self.inertia_factor)
        vz = v_out[:, 2]
        disc = vz**2 - 2.0 * g * (rim_z - self.table_plane)
        dt2 = np.where(disc >= 0, (vz + np.sqrt(np.maximum(disc, 0.0))) / g, vz / g)  # the apex where it stays below
        rim_y = first_y + v_out[:, 1] * dt2
        limit_excess, speed_excess = self._limit_excess(theta)[:2] if limits is None else limits
        return ThrowPrediction(released, t_rel, p0, v0, w0, first_y, t_rel + dt1, v_out, rim_y,
                               t_rel + dt1 + 2.0 * vz / g, slope, clearance, limit_excess, speed_excess)

    def _state_at(self, theta: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(2, m, k): joint angles and velocities of each row at time ``t`` (m,), cubic Hermite between grid steps."""
        x = np.clip(t / self.dt, 0.0, self.motion.n_steps - 1 - 1e-9)
        i = np.floor(x).astype(int)
        s = (x - i)[:, None]
        a, b = self.motion.at(theta, i), self.motion.at(theta, i + 1)  # (3, m, k) each
        h = self.dt
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        q = h00 * a[0] + h10 * h * a[1] + h01 * b[0] + h11 * h * b[1]
        qd = h00 * a[1] + h10 * h * a[2] + h01 * b[1] + h11 * h * b[2]
        return np.stack([q, qd])

    def _limit_excess(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(m,) each: the largest excess of the desired positions over the limits (rad) and of the speeds over
        theirs (rad/s), and their gradients (m, n_params) (the motion is affine in ``theta``: the gain at the
        step and joint of the largest excess)."""
        n_rows, n = theta.shape
        out = []
        for kind in (0, 1):  # positions, velocities
            x = np.einsum("mp,ptk->mtk", theta, self.motion.gain[kind]) + self.motion.offset[kind]  # (m, n_t, k)
            cands: list[np.ndarray] = []
            signs: list[float] = []
            if kind == 0:
                if self.upper is not None:
                    cands.append(x - self.upper)
                    signs.append(1.0)
                if self.lower is not None:
                    cands.append(self.lower - x)
                    signs.append(-1.0)
            elif self.speed_limits is not None:
                cands += [x - self.speed_limits, -x - self.speed_limits]
                signs += [1.0, -1.0]
            if not cands:
                out.append((np.full(n_rows, -math.inf), np.zeros((n_rows, n))))
                continue
            stacked = np.stack(cands)  # (c, m, n_t, k)
            flat = stacked.transpose(1, 0, 2, 3).reshape(n_rows, -1)
            best = np.argmax(flat, axis=1)
            c, t, k = np.unravel_index(best, stacked.shape[:1] + stacked.shape[2:])
            grad = np.asarray(signs)[c][:, None] * self.motion.gain[kind][:, t, k].T  # (m, n_params)
            out.append((flat[np.arange(n_rows), best], grad))
        (limit, dlimit), (speed, dspeed) = out
        return limit, speed, dlimit, dspeed

    def predict_with_jacobian(self, theta: np.ndarray, rim_z: float) -> tuple[ThrowPrediction, dict[str, np.ndarray]]:
        """The prediction at ``theta`` (n_params,) and the Jacobian (n_params,) of each of :data:`OUTPUTS`.

        Forward differences of step ``fd_step``: the release scan once for ``theta``; each perturbed row's
        margins only at the steps the prediction depends on (the crossing's two and the earlier peak's), which
        is exact while the crossing stays between the same two steps (a row where it moves is scanned whole).
        The limits' excesses are piecewise affine: their gradients are exact.
        """
        theta = np.asarray(theta, dtype=float)
        n = theta.shape[0]
        batch = np.vstack([theta, theta + self.fd_step * np.eye(n)])  # (1 + n, n)
        first0, margins0 = self._scan(theta[None, :])
        k, m0 = int(first0[0]), margins0[0]
        first = np.full(n + 1, k if k >= 0 else len(m0))
        before, at, peak = np.zeros(n + 1), np.zeros(n + 1), np.full(n + 1, -np.inf)
        moved = np.empty(0, dtype=int)
        if k > 0:
            j = self._peak(m0, k)
            steps = [k - 1, k] + ([j] if j >= 0 else [])
            local = self._margins_at(batch, np.array(steps))  # (1 + n, 2 or 3)
            local[0] = m0[steps]
            before, at = local[:, 0], local[:, 1]
            if j >= 0:
                peak = local[:, 2]
            moved = np.flatnonzero((before >= self.threshold) | (at < self.threshold))
            if moved.size:  # the crossing left its two steps: scan those rows whole
                exact = self.predict(batch[moved], rim_z)
        limit, speed, dlimit, dspeed = self._limit_excess(theta[None, :])
        pred = self._finish(batch, first, before, at, peak, rim_z, (np.repeat(limit, n + 1), np.repeat(speed, n + 1)))
        if moved.size:
            for name in OUTPUTS:
                getattr(pred, name)[moved] = getattr(exact, name)
        jac = {name: (getattr(pred, name)[1:] - getattr(pred, name)[0]) / self.fd_step for name in OUTPUTS}
        jac["limit_excess"], jac["speed_excess"] = dlimit[0], dspeed[0]
        return _row(pred, 0), jac


def _row(pred: ThrowPrediction, i: int) -> ThrowPrediction:
    return ThrowPrediction(**{f.name: getattr(pred, f.name)[i:i + 1] for f in fields(pred)})
