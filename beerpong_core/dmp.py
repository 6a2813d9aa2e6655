"""Discrete Dynamic Movement Primitives (the paper's section 2.1) and the 15-parameter policy.

One DMP per joint::

    tau * z' = alpha_y * (beta_y * (g - y) - z) + f(x)
    tau * y' = z
    tau * x' = -alpha_x * x
    f(x)     = weight_scale * x * sum_i psi_i(x) w_i / sum_i psi_i(x)
    psi_i(x) = exp(-h_i * (x - c_i)^2)

Choices the paper leaves open or prints garbled, made here and configurable:

* **Basis centres and widths.**  The printed formulas for ``c_i`` and ``h_i``
  are garbled.  We use the standard spacing: centres equally spaced in *time*
  over the movement, ``c_i = exp(-alpha_x * (i - 1) / (N - 1))`` for
  ``i = 1..N`` (so ``c_1 = 1`` at ``t = 0`` and ``c_N = exp(-alpha_x)`` at
  ``t = tau``), widths from the neighbour spacing,
  ``h_i = width_factor / (c_{i+1} - c_i)^2`` with ``h_N = h_{N-1}`` and the
  paper's factor ``width_factor = 10/13`` (neighbouring bases cross at
  ``exp(-10/13) = 0.46``).
* **Weight scale.**  The printed forcing term has no scale; with
  ``alpha_y * beta_y = 156`` a weight of the paper's initial size (|w| <= 0.5)
  would move a joint by a few milliradians.  We multiply by
  ``weight_scale = alpha_y * beta_y`` by default, which makes a weight an
  offset of the attractor in radians: ``w_i = 0.1`` pulls the joint 0.1 rad
  further while basis ``i`` is active.  ``weight_scale = 1`` gives the formula
  as printed.
* **Smooth start (optional, ``goal_filter = alpha_g``).**  As printed, a DMP
  starts with a jump in acceleration, ``(alpha_y beta_y (g - y0) + f(1)) /
  tau^2``; with the paper's release rule that jump throws the ball out of the
  holder in the first millisecond.  The variant used in Kober's ball-in-a-cup
  line of work filters the goal, ``tau g_f' = alpha_g (g - g_f)`` with
  ``g_f(0) = y0``, so the spring term starts at zero; we also gate the forcing
  term with the same onset, ``f -> (1 - exp(-alpha_g t / tau)) f``, so the
  acceleration starts at exactly zero.  The trajectory stays linear in the
  goals and weights (imitation by least squares still works).  ``None`` gives
  the paper's equations.
* **Integration.**  The paper integrated with Bogacki-Shampine RK23.  We use
  the exact zero-order-hold discretisation of the linear transformation
  system (``scipy.linalg.expm``) at the controller's step and run the
  resulting linear recurrence with SciPy's ``lfilter`` kernel (C speed, no
  per-step Python; :func:`_recurrence` says how it is loaded).  The phase ``x(t) = exp(-alpha_x t / tau)`` is exact; the
  forcing term is held constant over each step, so the result differs from a
  continuous solution by O(dt) (a test bounds it).

Parameter layout of :class:`DMPPolicy` (15 for three joints)::

    [g_1, g_2, g_3, w_1 (4), w_2 (4), w_3 (4)]

goals first (rad), then the weights of joint 1, 2, 3.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np
from scipy.linalg import expm

from .errors import ConfigError

__all__ = ["DMPConfig", "DMP", "DMPPolicy", "paper_initial_parameters"]


@dataclass(frozen=True)
class DMPConfig:
    """Constants of one joint's DMP (the paper's defaults)."""

    n_basis: int = 4
    alpha_y: float = 25.0
    beta_y: float = 25.0 / 4.0
    alpha_x: float = 25.0 / 4.0
    tau: float = 1.0  # s, movement duration: the bases span t in [0, tau]
    width_factor: float = 10.0 / 13.0
    weight_scale: float | None = None  # None: alpha_y * beta_y (weights in rad)
    goal_filter: float | None = None  # alpha_g of the smooth-start variant; None: the paper's equations

    def __post_init__(self) -> None:
        if self.n_basis < 1:
            raise ConfigError(f"n_basis must be >= 1, got {self.n_basis}", "use at least one basis function")
        if self.goal_filter is not None and not (self.goal_filter > 0 and np.isfinite(self.goal_filter)):
            raise ConfigError(f"goal_filter must be a positive number or None, got {self.goal_filter!r}")
        for name in ("alpha_y", "beta_y", "alpha_x", "tau", "width_factor"):
            if not (getattr(self, name) > 0 and np.isfinite(getattr(self, name))):
                raise ConfigError(f"DMP constant {name} must be a positive number, got {getattr(self, name)!r}")

    @property
    def scale(self) -> float:
        return self.alpha_y * self.beta_y if self.weight_scale is None else float(self.weight_scale)


class DMP:
    """A single-joint discrete DMP with the configuration ``config``."""

    def __init__(self, config: DMPConfig = DMPConfig()) -> None:
        self.config = config
        n = config.n_basis
        if n == 1:
            self.centres = np.array([1.0])
            self.widths = np.array([config.width_factor])
        else:
            self.centres = np.exp(-config.alpha_x * np.arange(n) / (n - 1))  # (n_basis,)
            gaps = np.diff(self.centres)
            self.widths = config.width_factor / np.append(gaps, gaps[-1]) ** 2  # (n_basis,)

    # ---------------------------------------------------------------- phase
    def phase(self, t: np.ndarray) -> np.ndarray:
        return np.exp(-self.config.alpha_x * np.asarray(t, dtype=float) / self.config.tau)

    def onset(self, t: np.ndarray) -> np.ndarray:
        """(n,) gate of the smooth-start variant, ``1 - exp(-alpha_g t / tau)`` (ones without it)."""
        t = np.asarray(t, dtype=float)
        if self.config.goal_filter is None:
            return np.ones_like(t)
        return -np.expm1(-self.config.goal_filter * t / self.config.tau)

    def forcing_features(self, t: np.ndarray) -> np.ndarray:
        """(n, n_basis) matrix ``Phi`` with ``f(t) = Phi @ w`` (including the onset gate)."""
        x = self.phase(t)[:, None]  # (n, 1)
        psi = np.exp(-self.widths * (x - self.centres) ** 2)  # (n, n_basis)
        return (self.config.scale * self.onset(t))[:, None] * x * psi / psi.sum(axis=1, keepdims=True)

    def _goal_input(self, t: np.ndarray, goal: float, y0: float) -> np.ndarray:
        """(n,) ``alpha_y beta_y (g_f(t) - g) / tau^2``: the filtered goal's lag (zeros without the filter)."""
        c = self.config
        if c.goal_filter is None:
            return np.zeros_like(np.asarray(t, dtype=float))
        return c.alpha_y * c.beta_y * (y0 - goal) * np.exp(-c.goal_filter * np.asarray(t) / c.tau) / c.tau**2

    def _discrete_system(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact ZOH discretisation of ``s' = A s + B u`` with ``s = (y - g, y')``, ``u = f / tau^2``."""
        return _zoh(self.config, float(dt))

    def rollout(self, goal: float, weights: np.ndarray, y0: float, dt: float, n_steps: int,
                yd0: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integrate from ``(y0, yd0)`` for ``n_steps`` steps of ``dt``.

        Returns ``(y, yd, ydd)``, each (n_steps + 1,), at ``t = k * dt``.
        """
        c = self.config
        t = np.arange(n_steps + 1) * dt  # (n,)
        w = np.asarray(weights, dtype=float)
        mid = t + 0.5 * dt
        u = self.forcing_features(mid) @ w / c.tau**2 + self._goal_input(mid, goal, y0)  # (n,) held over each step
        ad, bd = self._discrete_system(dt)
        s0 = np.array([y0 - goal, yd0])
        if n_steps < 1:  # the initial state only
            ydd0 = -(c.alpha_y * c.beta_y / c.tau**2) * s0[0] - (c.alpha_y / c.tau) * yd0 \
                + self.forcing_features(t) @ w / c.tau**2 + self._goal_input(t, goal, y0)
            return np.array([float(y0)]), np.array([float(yd0)]), ydd0
        s1 = ad @ s0 + bd * u[0]
        # Cayley-Hamilton: every output of s_{k+1} = Ad s_k + Bd u_k obeys
        # e_k - tr e_{k-1} + det e_{k-2} = (n1 u_{k-1} + n0 u_{k-2}) for k >= 2.
        a = np.array([1.0, -np.trace(ad), np.linalg.det(ad)])
        adj = np.array([[-ad[1, 1], ad[0, 1]], [ad[1, 0], -ad[0, 0]]])
        out = []
        for row in (0, 1):  # position error, velocity
            cvec = np.eye(2)[row]
            n1, n0 = cvec @ bd, cvec @ adj @ bd
            e = np.empty(n_steps + 1)
            e[0], e[1] = cvec @ s0, cvec @ s1
            if n_steps >= 2:
                v = n1 * u[1:-1] + n0 * u[:-2]  # (n - 2,)
                e[2:] = _recurrence(a, v, e[1], e[0])
            out.append(e[: n_steps + 1])
        err, yd = out
        k = c.alpha_y * c.beta_y / c.tau**2
        ydd = (-k * err - (c.alpha_y / c.tau) * yd + self.forcing_features(t) @ w / c.tau**2
               + self._goal_input(t, goal, y0))
        return err + goal, yd, ydd

    def fit(self, t: np.ndarray, y: np.ndarray, goal: float | None = None) -> tuple[float, np.ndarray]:
        """Imitation: the ``(goal, weights)`` whose rollout best reproduces a demonstration.

        ``t`` (n,) equally spaced times from 0, ``y`` (n,) positions.  The goal
        defaults to the last position; the weights solve the least-squares
        problem ``Phi w = tau^2 y'' + alpha_y tau y' - alpha_y beta_y (g - y)``
        with derivatives by central differences.
        """
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        c = self.config
        g = float(y[-1]) if goal is None else float(goal)
        yd = np.gradient(y, t, edge_order=2)
        ydd = np.gradient(yd, t, edge_order=2)
        target = (c.tau**2 * ydd + c.alpha_y * c.tau * yd - c.alpha_y * c.beta_y * (g - y)
                  - c.tau**2 * self._goal_input(t, g, float(y[0])))
        phi = self.forcing_features(t)
        w, *_ = np.linalg.lstsq(phi, target, rcond=None)
        return g, w


@lru_cache(maxsize=64)
def _zoh(c: DMPConfig, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad (2, 2), Bd (2,))``, cached: every rollout at one step size shares them."""
    k = c.alpha_y * c.beta_y / c.tau**2
    d = c.alpha_y / c.tau
    aug = np.zeros((3, 3))
    aug[:2, :2] = [[0.0, 1.0], [-k, -d]]
    aug[1, 2] = 1.0
    m = expm(aug * dt)
    return m[:2, :2], m[:2, 2]


@dataclass(frozen=True)
class DMPPolicy:
    """The paper's policy: one DMP per active joint, parameters ``[goals, weights...]``.

    ``start`` holds the joints' initial positions (rad), which are the DMPs'
    ``y0`` (the robot starts at rest there).
    """

    start: tuple[float, ...]
    joint_names: tuple[str, ...] = ("shoulder", "elbow", "wrist")
    config: DMPConfig = field(default_factory=DMPConfig)

    def __post_init__(self) -> None:
        if len(self.start) != len(self.joint_names):
            raise ConfigError(f"{len(self.start)} start positions for {len(self.joint_names)} joints")

    @cached_property
    def _dmp(self) -> DMP:
        return DMP(self.config)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_params(self) -> int:
        return self.n_joints * (1 + self.config.n_basis)

    def split(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(goals (n_joints,), weights (n_joints, n_basis))`` from a parameter vector."""
        p = self.validate(params)
        return p[: self.n_joints], p[self.n_joints:].reshape(self.n_joints, self.config.n_basis)

    def join(self, goals: Sequence[float], weights: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(goals, float), np.asarray(weights, float).ravel()])

    def validate(self, params: np.ndarray) -> np.ndarray:
        """The parameters as a (n_params,) float array; :class:`ConfigError` if not finite or mis-shaped."""
        try:
            p = np.asarray(params, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"parameters are not numbers: {exc}", f"pass {self.n_params} floats") from None
        if p.shape != (self.n_params,):
            raise ConfigError(
                f"parameters have shape {p.shape}, expected ({self.n_params},)",
                f"pass {self.n_params} floats laid out as [goals ({self.n_joints}), "
                f"weights ({self.n_joints}x{self.config.n_basis})]",
            )
        if not np.all(np.isfinite(p)):
            bad = np.flatnonzero(~np.isfinite(p)).tolist()
            raise ConfigError(f"parameters are not finite at indices {bad}",
                              "replace NaN/inf entries with finite values")
        return p

    def trajectory(self, params: np.ndarray, dt: float,
                   duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(t (n,), q (n, n_joints), qd, qdd)`` from 0 to ``duration`` at step ``dt``."""
        goals, weights = self.split(params)
        n_steps = int(round(duration / dt))
        dmp = self._dmp
        cols = [dmp.rollout(goals[j], weights[j], self.start[j], dt, n_steps) for j in range(self.n_joints)]
        q, qd, qdd = (np.stack([c[i] for c in cols], axis=1) for i in range(3))  # (n, n_joints) each
        return np.arange(n_steps + 1) * dt, q, qd, qdd


def paper_initial_parameters(rng: np.random.Generator, n_basis: int = 4) -> np.ndarray:
    """The paper's initialisation (section 3.1.1), in the paper's joint convention.

    ``[1.25 + 0.2 e, 1.2 + 0.2 e, 0.4 e, e (3 x n_basis)]`` with every ``e``
    drawn independently from U[-0.5, 0.5].  A simulator maps it to its own
    joint convention (see ``Simulator.initial_parameters``).
    """
    e = rng.uniform(-0.5, 0.5, size=3 + 3 * n_basis)
    goals = np.array([1.25, 1.2, 0.0]) + np.array([0.2, 0.2, 0.4]) * e[:3]
    return np.concatenate([goals, e[3:]])


def _recurrence(a: np.ndarray, v: np.ndarray, e1: float, e0: float) -> np.ndarray:
    """``e_k = v_k - a_1 e_{k-1} - a_2 e_{k-2}`` from ``e_{-1} = e1``, ``e_{-2} = e0``: (n,) for ``v`` (n,).

    Exactly ``scipy.signal.lfilter([1], a, v, zi=lfiltic([1], a, [e1, e0]))[0]``,
    bit for bit (``tests/test_dmp.py`` compares them): the initial state is
    lfiltic's own arithmetic, and the filter is lfilter's own C kernel,
    ``scipy.signal._sigtools._linear_filter``, loaded by path.  ``import
    scipy.signal`` costs 1.3 s on this project's machine (it imports
    scipy.stats), and every ``bp`` command that throws paid it for this one
    kernel.  Where the kernel cannot be loaded so (another SciPy layout),
    ``scipy.signal`` is imported as usual.
    """
    y = np.asarray([e1, e0], dtype=float)
    zi = np.zeros(2)
    zi[0] -= np.sum(a[1:] * y[:2])  # lfiltic with b = [1], N = 2
    zi[1] -= np.sum(a[2:] * y[:1])
    kernel = _linear_filter()
    if kernel is None:
        from scipy.signal import lfilter

        return lfilter([1.0], a, v, zi=zi)[0]
    return kernel(np.atleast_1d(np.asarray([1.0])), np.atleast_1d(a), np.asarray(v), -1, zi)[0]


@lru_cache(maxsize=1)
def _linear_filter():
    """SciPy's ``_linear_filter`` (lfilter's kernel) without importing ``scipy.signal``, or None."""
    import importlib.machinery
    import importlib.util
    import os
    import sys

    import scipy

    name = "scipy.signal._sigtools"
    if name in sys.modules:
        return getattr(sys.modules[name], "_linear_filter", None)
    folder = os.path.join(os.path.dirname(scipy.__file__), "signal")
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(folder, "_sigtools" + suffix)
        if not os.path.exists(path):
            continue
        try:
            spec = importlib.util.spec_from_file_location(name, path)
            if spec is None or spec.loader is None:
                return None
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except (ImportError, OSError, AttributeError):
            return None
        sys.modules[name] = module  # a later import scipy.signal finds its kernel loaded
        return getattr(module, "_linear_filter", None)
    return None

