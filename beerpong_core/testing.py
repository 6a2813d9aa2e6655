"""Conformance checks for plugin authors (like scikit-learn's ``check_estimator``).

Run them in your plugin's own test suite::

    from beerpong_core.testing import check_simulator, check_learner

    def test_my_simulator():
        check_simulator(MySimulator())

    def test_my_learner():
        check_learner(MyLearner)

Each check raises :class:`AssertionError` with a message naming the broken
rule; the built-in plugins pass them (see ``tests/test_conformance.py``).
"""

from __future__ import annotations

import inspect
import json
import math
from typing import Any

import numpy as np

from .protocols import Learner, Scenario, Simulator
from .rollout import STATUSES, Bounce, Rollout

__all__ = ["check_simulator", "check_learner", "check_scenario", "LineSimulator", "assert_user_error", "last_json"]


def check_simulator(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """The Simulator contract: protocol, config, bounds, determinism, never raising on bad parameters."""
    assert isinstance(sim, Simulator), f"{type(sim).__name__} lacks Simulator members (see beerpong_core.protocols)"
    cfg = sim.config()
    try:
        json.dumps(cfg)
    except TypeError as exc:
        raise AssertionError(f"config() is not JSON-serialisable: {exc}") from None
    low, high = sim.cup_range
    assert low <= sim.default_cup <= high, "default_cup lies outside cup_range"
    cup = np.asarray(sim.cup_position(sim.default_cup), dtype=float)
    assert cup.shape == (3,) and np.all(np.isfinite(cup)), "cup_position must give 3 finite numbers"
    assert abs(cup[1] - sim.default_cup) < 1e-9, "cup_position(d)[1] must equal the distance d"
    lo, hi = (np.asarray(b, dtype=float) for b in sim.parameter_bounds())
    assert lo.shape == hi.shape == (sim.n_params,) and np.all(lo <= hi), "parameter_bounds must be two (n_params,) arrays, low <= high"
    rng = np.random.default_rng(seed)
    for _ in range(n_random):
        p = np.asarray(sim.initial_parameters(rng), dtype=float)
        assert p.shape == (sim.n_params,), f"initial_parameters gave shape {p.shape}, expected ({sim.n_params},)"
        a, b = sim.simulate(p, cup), sim.simulate(p, cup)
        assert isinstance(a, Rollout), "simulate must return a beerpong_core.rollout.Rollout"
        assert a == b, "simulate is not deterministic: equal inputs gave different rollouts"
        assert a.status in STATUSES
        assert np.array_equal(a.parameters, p), "the rollout must record the parameters it simulated"
        assert np.allclose(a.cup_position, cup), "the rollout must record the cup it was thrown at"
        assert 0.0 <= a.reward <= 1.0 or a.status != "ok", "reward must lie in [0, 1]"
        assert all(b_.time >= a.release_time - 1e-9 for b_ in a.bounces), "bounces must come after release"
    for bad in (np.full(sim.n_params, np.nan), np.full(sim.n_params, np.inf), np.zeros(sim.n_params + 1)):
        r = sim.simulate(bad, cup)
        assert r.status == "invalid_parameters" and r.reward == 0.0, \
            "bad parameters must give status invalid_parameters and reward 0, not raise"


def check_scenario(scenario: Any, n: int = 50) -> None:
    assert isinstance(scenario, Scenario), f"{type(scenario).__name__} lacks Scenario members"
    first = [scenario.cup_distance(k) for k in range(n)]
    again = [scenario.cup_distance(k) for k in reversed(range(n))][::-1]
    assert first == again, "cup_distance(k) must be a pure function of k"
    json.dumps(scenario.config())


class LineSimulator:
    """A tiny exact simulator for learner tests: ``d2 = a . theta + c``, reward Gaussian in ``d2 - cup``.

    It satisfies :class:`~beerpong_core.protocols.Simulator` and costs
    microseconds, so learner checks run without physics.
    """

    name = "line"
    cup_range = (2.0, 3.7)
    default_cup = 2.8

    def __init__(self, n_params: int = 15, seed: int = 0, width: float = 0.05) -> None:
        rng = np.random.default_rng(seed)
        self.n_params = n_params
        self.a = rng.normal(0.0, 1.0, n_params)
        self.c = 2.0
        self.width = width

    def config(self) -> dict[str, Any]:
        return {"a": self.a.tolist(), "c": self.c, "width": self.width}

    def cup_position(self, distance: float) -> np.ndarray:
        return np.array([0.0, float(distance), 0.8])

    def initial_parameters(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-0.5, 0.5, self.n_params)

    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.full(self.n_params, -3.0), np.full(self.n_params, 3.0)

    def d2(self, params: np.ndarray) -> float:
        return float(self.a @ params + self.c)

    def simulate(self, params: np.ndarray, cup_position: np.ndarray, *, record_trajectory: bool = False) -> Rollout:
        p = np.asarray(params, dtype=float)
        if p.shape != (self.n_params,) or not np.all(np.isfinite(p)):
            return Rollout(parameters=np.full(self.n_params, np.nan) if p.shape != (self.n_params,) else p,
                           cup_position=cup_position, reward=0.0, status="invalid_parameters")
        d2 = self.d2(p)
        t = float(cup_position[1])
        bounces = (Bounce(0.5, [0.0, 0.5 * (d2 + 0.5), 0.82], "table"), Bounce(0.9, [0.0, d2, 0.82], "table"))
        reward = math.exp(-((d2 - t) ** 2) / (2 * self.width**2))
        return Rollout(parameters=p, cup_position=cup_position, reward=reward, bounces=bounces,
                       success=abs(d2 - t) < 0.02, release_time=0.1, release_position=[0, 0, 1],
                       release_velocity=[0, 3, 1], final_position=[0, d2, 0.82], end_time=1.0)


def check_learner(cls: type, *, n_rounds: int = 4, seed: int = 0) -> None:
    """The Learner contract on a :class:`LineSimulator`: hyperparameters, setup, ask/tell, reproducibility."""
    declared = dict(getattr(cls, "hyperparameters", {}))
    sig = inspect.signature(cls.__init__)
    params = [p for p in sig.parameters.values() if p.name != "self"]
    names = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    assert set(declared) == names, (f"{cls.__name__}.hyperparameters {sorted(declared)} must name exactly the "
                                    f"__init__ keyword arguments {sorted(names)}")
    for p in params:
        assert p.default is not inspect.Parameter.empty, f"hyperparameter {p.name} needs a default"
    learner = cls()
    assert isinstance(learner, Learner), f"{cls.__name__} lacks Learner members (see beerpong_core.protocols)"
    assert learner.get_params() == {p.name: p.default for p in params}, "get_params() must return the __init__ values"
    before = set(vars(learner))
    sim = LineSimulator()

    def run() -> list[np.ndarray]:
        lr = cls()
        lr.setup(sim.n_params, sim.parameter_bounds(), sim.initial_parameters(np.random.default_rng(seed)), seed)
        asked = []
        for _ in range(n_rounds):
            cup = sim.cup_position(sim.default_cup)
            batch = np.asarray(lr.ask(cup))
            assert batch.ndim == 2 and batch.shape[1] == sim.n_params, "ask must return (n_batch, n_params)"
            lo, hi = sim.parameter_bounds()
            assert np.all(batch >= lo - 1e-9) and np.all(batch <= hi + 1e-9), "ask must stay within the bounds"
            lr.tell([sim.simulate(p, cup) for p in batch])
            asked.append(batch)
        return asked, lr

    first, fitted = run()
    second, _ = run()
    assert all(np.array_equal(a, b) for a, b in zip(first, second)), "the same seed must give the same proposals"
    new = set(vars(fitted)) - before
    public = [n for n in new if not n.startswith("_")]
    bad = [n for n in public if not n.endswith("_")]
    assert not bad, f"learned state must live in attributes ending in '_' (set by setup): {bad}"
    fitted.warm_start([sim.simulate(np.zeros(sim.n_params), sim.cup_position(2.2))])


def assert_user_error(result: Any, *fragments: str) -> str:
    """A ``click.testing`` result of a user mistake: exit 2, ``Error:``, every fragment, no traceback.

    For plugin authors testing their ``bp`` commands as the built-ins do.  Returns the output.
    """
    out = result.output
    assert result.exit_code == 2, (result.exit_code, out, result.exception)
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Error:" in out, out
    assert "Traceback" not in out, out
    for f in fragments:
        assert f in out, (f, out)
    return out


def last_json(result: Any) -> dict:
    """The JSON object on the last line of a successful command's standard output."""
    assert result.exit_code == 0, (result.output, result.exception)
    return json.loads(result.stdout.strip().splitlines()[-1])
