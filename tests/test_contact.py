"""The Hunt-Crossley restitution law (beerpong_sim_drake.contact) against a direct integration."""

from __future__ import annotations

import pytest

pytest.importorskip("pydrake")

from beerpong_sim_drake.contact import dissipation_for, restitution_of
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp


def integrated_restitution(alpha: float) -> float:
    """Restitution of X'' = -X (1 + alpha X')_+ from X = 0, X' = 1, by numerical integration."""
    def rhs(t, y):
        x, v = y
        return [v, -x * max(0.0, 1.0 + alpha * v)]

    def leaves(t, y):
        return y[0] if t > 1e-9 else 1.0

    leaves.terminal, leaves.direction = True, -1
    sol = solve_ivp(rhs, [0.0, 100.0], [0.0, 1.0], events=leaves, rtol=1e-11, atol=1e-13, max_step=0.01)
    return -float(sol.y_events[0][0][1])


@pytest.mark.parametrize("alpha", [0.01, 0.2, 1.05, 3.0, 20.0])
def test_closed_form_matches_the_integrated_impact(alpha):
    assert restitution_of(alpha) == pytest.approx(integrated_restitution(alpha), abs=1e-6)


def test_the_first_order_rule_is_wrong_for_lossy_surfaces():
    # e ~ 1 - 2/3 alpha gives 0.3 at alpha = 1.05; the impact really keeps 58 % of its speed
    assert restitution_of(1.05) == pytest.approx(0.581, abs=1e-3)


@settings(max_examples=50, deadline=None)
@given(e=st.floats(0.01, 0.999), speed=st.floats(0.1, 10.0))
def test_dissipation_for_inverts_restitution_of(e, speed):
    d = dissipation_for(e, speed)
    assert d > 0.0
    assert restitution_of(d * speed) == pytest.approx(e, abs=1e-9)


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.2, float("nan")])
def test_unreachable_restitution_is_refused(bad):
    with pytest.raises(ValueError, match="restitution"):
        dissipation_for(bad, 4.0)
