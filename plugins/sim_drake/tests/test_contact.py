"""The contact law's restitution: closed forms against a direct integration, and their inverse (no Drake needed)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from beerpong_sim_drake.contact import damping_for, damping_ratio_for, restitution_of


def integrated_restitution(zeta: float, speed: float = 1.0) -> float:
    """Integrate x'' = -x - 2 zeta x' from x = 0, x' = speed until the force x + 2 zeta x' reaches 0."""
    def force_zero(t, y):
        return y[0] + 2.0 * zeta * y[1]

    force_zero.terminal, force_zero.direction = True, -1
    sol = solve_ivp(lambda t, y: [y[1], -y[0] - 2.0 * zeta * y[1]], [0.0, 100.0], [0.0, speed],
                    events=force_zero, rtol=1e-11, atol=1e-13)
    return -sol.y_events[0][0][1] / speed


@pytest.mark.parametrize("zeta", [0.01, 0.04, 0.2, 0.5, 0.7071, 0.9, 1.0, 1.3, 3.0])
def test_closed_form_matches_integration(zeta):
    assert restitution_of(zeta) == pytest.approx(integrated_restitution(zeta), abs=1e-8)


@pytest.mark.parametrize("speed", [0.5, 1.0, 4.0, 8.0, 20.0])
def test_restitution_does_not_depend_on_impact_speed(speed):
    """The law is linear: an impact at any speed is the impact at 1 m/s scaled."""
    assert integrated_restitution(0.3, speed) == pytest.approx(restitution_of(0.3), abs=1e-8)


@given(st.floats(min_value=0.01, max_value=1.0))
def test_damping_ratio_for_inverts_restitution_of(e):
    assert restitution_of(damping_ratio_for(e)) == pytest.approx(e, abs=1e-10)


def test_damping_for_scales_with_stiffness_and_mass():
    c = damping_for(0.88, 1e5, 0.0027)
    assert c == pytest.approx(2.0 * damping_ratio_for(0.88) * math.sqrt(1e5 * 0.0027))
    assert damping_for(1.0, 1e5, 0.0027) == 0.0


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.01, float("nan")])
def test_restitution_outside_its_range_is_refused(bad):
    with pytest.raises(ValueError):
        damping_ratio_for(bad)
