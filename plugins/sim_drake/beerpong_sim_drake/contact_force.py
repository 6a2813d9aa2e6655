"""The force element that makes the ball bounce: the contact law of ``contact.py``, and optional air drag.

A Drake ``LeafSystem`` between the ball-phase plant and its applied-force
input.  At every derivative evaluation it asks SceneGraph for the signed
distance from the ball's centre to every scene geometry within one ball
radius (``QueryObject.ComputeSignedDistanceToPoint``: the exact distance to
Drake's box, cylinder and panel shapes, and the outward normal), and for
each geometry the ball presses into applies

* the normal force ``max(0, k x + c x')`` of the geometry's material, at the
  ball's contact point (``contact.py``: restitution independent of speed);
* Coulomb friction against the slip of the contact point (including the
  ball's spin), ``mu`` exactly as configured for that surface, regularised
  below ``stiction_tolerance`` as Drake's own point contact regularises it;

and, with ``drag_factor > 0``, quadratic air drag ``-drag_factor |v| v`` at
the centre.  Drake's own contact between the ball and the scene is filtered
out, so these are the only forces besides gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem

__all__ = ["Material", "BallContactForce"]


@dataclass(frozen=True)
class Material:
    """Contact of the ball with one surface: stiffness k (N/m), dashpot c (N s/m), friction mu."""

    stiffness: float
    damping: float
    friction: float


class BallContactForce(LeafSystem):
    """Contact and drag forces on the ball (the plant's only applied spatial force)."""

    def __init__(self, plant, ball, materials: dict, radius: float, stiction_tolerance: float,
                 drag_factor: float = 0.0) -> None:
        super().__init__()
        self._materials = dict(materials)  # GeometryId -> Material
        self._radius = float(radius)
        self._stiction = float(stiction_tolerance)
        self._drag = float(drag_factor)
        self._ball_index = ball.index()
        nq = plant.num_positions()
        pos = ball.floating_positions_start()
        vel = nq + ball.floating_velocities_start_in_v()
        self._p_rows = slice(pos + 4, pos + 7)  # after the quaternion
        self._w_rows = slice(vel, vel + 3)  # angular velocity in the world frame
        self._v_rows = slice(vel + 3, vel + 6)
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        self._no_force = self._applied(np.zeros(3), np.zeros(3))
        self.DeclareAbstractOutputPort("forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
                                       self._calc)

    def state_input(self):
        return self._state

    def query_input(self):
        return self._query

    def contact_forces(self, p: np.ndarray, v: np.ndarray, w: np.ndarray, query) -> tuple[np.ndarray, np.ndarray]:
        """``(force (3,), torque (3,))`` on the ball at centre ``p`` with velocity ``v`` and spin ``w``."""
        wrench = self._wrench(p, v, w, query)
        if wrench is None:
            return np.zeros(3), np.zeros(3)
        fx, fy, fz, tx, ty, tz = wrench
        return np.array([fx, fy, fz]), np.array([tx, ty, tz])

    def _wrench(self, p: np.ndarray, v: np.ndarray, w: np.ndarray, query) -> tuple[float, ...] | None:
        """``(fx, fy, fz, tx, ty, tz)`` on the ball, or None when no force acts (no contact, no drag).

        Written on plain floats: it runs at every derivative evaluation, where
        numpy's per-call overhead on 3-vectors (``np.cross``) cost 5x the
        distance query itself.  Most evaluations in a zone are in flight: they
        return at once, without reading the velocities or building a force
        (measured: 9 us an evaluation in flight, 18 us one in contact).
        """
        r = self._radius
        # the ball's own sphere is always among the hits (its centre is inside it): keep the surfaces it presses into
        pressed = [(hit, material) for hit in query.ComputeSignedDistanceToPoint(p, r)
                   if hit.distance < r and (material := self._materials.get(hit.id_G)) is not None]
        if not pressed and self._drag <= 0.0:
            return None
        vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
        wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
        fx = fy = fz = tx = ty = tz = 0.0
        if self._drag > 0.0:
            k = -self._drag * math.sqrt(vx * vx + vy * vy + vz * vz)
            fx, fy, fz = k * vx, k * vy, k * vz
        for hit, material in pressed:
            depth = r - hit.distance
            nx, ny, nz = (float(c) for c in hit.grad_W)  # unit, out of the surface towards the ball's centre
            ax, ay, az = -r * nx, -r * ny, -r * nz  # centre -> contact point
            # velocity of the ball's contact point: v + w x arm
            cx, cy, cz = vx + wy * az - wz * ay, vy + wz * ax - wx * az, vz + wx * ay - wy * ax
            vn = cx * nx + cy * ny + cz * nz  # < 0 while pressing in
            fn = material.stiffness * depth - material.damping * vn
            if fn <= 0.0:
                continue
            gx, gy, gz = fn * nx, fn * ny, fn * nz
            sx, sy, sz = cx - vn * nx, cy - vn * ny, cz - vn * nz  # slip
            slip = math.sqrt(sx * sx + sy * sy + sz * sz)
            if slip > 0.0:
                s = slip / self._stiction
                mu = material.friction * (s * (2.0 - s) if s < 1.0 else 1.0)
                q = mu * fn / slip
                gx, gy, gz = gx - q * sx, gy - q * sy, gz - q * sz
            fx, fy, fz = fx + gx, fy + gy, fz + gz
            tx, ty, tz = tx + ay * gz - az * gy, ty + az * gx - ax * gz, tz + ax * gy - ay * gx  # arm x force
        return fx, fy, fz, tx, ty, tz

    def _applied(self, torque: np.ndarray, force: np.ndarray) -> list:
        applied = ExternallyAppliedSpatialForce()
        applied.body_index = self._ball_index
        applied.p_BoBq_B = np.zeros(3)
        applied.F_Bq_W = SpatialForce(torque, force)
        return [applied]

    def _calc(self, context, output) -> None:
        x = self._state.Eval(context)
        wrench = self._wrench(x[self._p_rows], x[self._v_rows], x[self._w_rows], self._query.Eval(context))
        if wrench is None:
            output.set_value(self._no_force)  # the same zero force, built once
            return
        fx, fy, fz, tx, ty, tz = wrench
        output.set_value(self._applied(np.array([tx, ty, tz]), np.array([fx, fy, fz])))
