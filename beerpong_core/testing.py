"""The conformance kit for plugin authors (like scikit-learn's ``check_estimator`` and gymnasium's ``check_env``).

In a plugin's own test file, three lines run every check, one pytest test each::

    from beerpong_core.testing import parametrize_with_checks

    @parametrize_with_checks(learners=[MyLearner], scenarios=[MyScenario], simulators=[MySimulator])
    def test_conformance(check):
        check()

Or call a whole group at once: ``check_learner(MyLearner)``,
``check_simulator(MySimulator())``, ``check_scenario(MyScenario, cup_range=(2, 3.7))``.
``bp plugins --check`` runs the same checks on every installed plugin and
prints a line per check; beerpong's own suite runs them on every registered
plugin (``tests/test_conformance.py``).

A failed check raises :class:`AssertionError` naming the plugin, the check
and the missing member or the broken contract (an exception the plugin's
own code raised becomes one too, chained to it).  One fault fails one check:
the checks that build on another one's work (the built simulator or
scenario, owned by ``members``; the learner built with its defaults, owned
by ``get_params``; the 40-rollout run, owned by ``ask_tell``; a prefix told,
owned by ``tell_prefix``) raise :class:`CheckSkipped` ("skipped: depends on
ask_tell, which failed") when it failed, which pytest reports as a skip and
``bp plugins --check`` as ``skip``.  What is checked:

* learners: a ``name``; ``hyperparameters`` naming exactly the ``__init__``
  keywords, each with a default of the declared type; ``get_params``; known
  ``capabilities``; ``ask`` within the bounds, of ``batch_size`` rows, for 40
  rollouts (past any initial design, into the planning); the same proposals
  for the same seed; learned state in attributes ending ``_``; ``tell``
  accepting a prefix of the batch; ``warm_start`` with rollouts from other
  cups; and in the learning loop, one cup per batch and every rollout told.
* simulators: the protocol's members; a JSON config; the cup range and
  positions; bounds and initial parameters; determinism; the record of what
  was simulated; reward in [0, 1]; bad parameters giving
  ``invalid_parameters`` instead of raising; a ``task()`` consistent with the rest.
* scenarios: a ``name``; the factory taking ``cup``, ``cup_range`` and
  ``seed``; declared ``options``; ``cup_distance`` a pure function of ``k``
  inside the simulator's cup range; a JSON config.
"""

from __future__ import annotations

import inspect
import json
import math
import typing
import unittest
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .protocols import Learner, Scenario, Simulator
from .rollout import STATUSES, Bounce, Rollout

__all__ = ["Check", "CheckSkipped", "check_simulator", "check_learner", "check_scenario", "learner_checks",
           "simulator_checks", "scenario_checks", "registry_checks", "parametrize_with_checks", "LineSimulator", "assert_user_error",
           "last_json"]

#: Rollouts the learner checks run: past OSP's 8-rollout initial design, well into its planning.
LEARNER_ROLLOUTS = 40


@dataclass(frozen=True)
class Check:
    """One named conformance check of one plugin; call it to run it (raises :class:`AssertionError`)."""

    kind: str  # "learner", "simulator", "scenario"
    plugin: str  # the plugin's name
    name: str  # the check's name
    run: Callable[[], None]

    @property
    def id(self) -> str:
        return f"{self.kind}:{self.plugin}:{self.name}"

    def __call__(self) -> None:
        try:
            self.run()
        except CheckSkipped as exc:
            raise CheckSkipped(f"{self.kind} {self.plugin!r} skips {self.name}: skipped: {exc}") from None
        except AssertionError as exc:
            raise AssertionError(f"{self.kind} {self.plugin!r} fails {self.name}: {exc}") from None
        except Exception as exc:  # the plugin's own code raised: a failure of this check, the traceback kept
            raise AssertionError(f"{self.kind} {self.plugin!r} fails {self.name}: {type(exc).__name__}: {exc}") from exc


class CheckSkipped(unittest.SkipTest):
    """A check not run because one it depends on failed (that one reports the fault; pytest shows this one as
    skipped, ``bp plugins --check`` as ``skip``)."""


class _Shared:
    """What several checks of one plugin use (the built plugin, the 40-rollout run), each computed once.

    Each is owned by one check (``members``, ``get_params``, ``ask_tell``, ...): that check reports the
    failure, and every other check needing it is skipped, "depends on ask_tell, which failed", so one fault
    is one failed check.
    """

    def __init__(self) -> None:
        self.outcomes: dict[str, tuple[bool, Any]] = {}

    def get(self, owner: str, compute: Callable[[], Any], caller: str) -> Any:
        if owner not in self.outcomes:
            try:
                self.outcomes[owner] = (True, compute())
            except CheckSkipped:
                raise  # it depends on another shared value, which failed: that check reports it
            except Exception as exc:  # noqa: BLE001 - AssertionError or the plugin's own exception
                self.outcomes[owner] = (False, exc)
        ok, value = self.outcomes[owner]
        if ok:
            return value
        if caller == owner:
            raise value
        raise CheckSkipped(f"depends on {owner}, which failed")


def _fail(message: str) -> None:
    raise AssertionError(message)


def _resolve(obj: Any) -> Any:
    from .plugins import Lazy

    return obj.resolve() if isinstance(obj, Lazy) else obj


def _is_factory(obj: Any, member: str) -> bool:
    """Whether ``obj`` makes the plugin (a class, or a callable without the plugin's ``member``) or is it."""
    return isinstance(obj, type) or (callable(obj) and not hasattr(obj, member))


def _check_members(obj: Any, members: tuple[str, ...], protocol: type, check_name: bool = True) -> None:
    """The protocol's members are there, its methods are methods, and ``name`` is a non-empty str."""
    where = f"see beerpong_core.protocols.{protocol.__name__}"
    missing = [m for m in members if not hasattr(obj, m)]
    if missing:
        _fail(f"missing {protocol.__name__} members {missing} ({where})")
    for m in members:
        value, expected = getattr(obj, m), getattr(protocol, m, None)
        if callable(expected) and not callable(value):
            args = ", ".join(p for p in inspect.signature(expected).parameters if p != "self")
            doc = (inspect.getdoc(expected) or "").split("\n\n")[0].replace("\n", " ")
            _fail(f"{m} is {value!r}, not a method: {protocol.__name__} needs the method {m}({args})"
                  + (f", {doc[0].lower()}{doc[1:]}" if doc else "") + f" ({where})")
        if value is None and not callable(expected) and m != "name":
            _fail(f"{m} is None; {protocol.__name__}.{m} must be set ({where})")
    if not isinstance(obj, protocol):  # what the runtime check wants beyond the above
        _fail(f"{type(obj).__name__} is not a {protocol.__name__} ({where})")
    if check_name and not (isinstance(obj.name, str) and obj.name):
        _fail(f"name must be a non-empty str, got {obj.name!r}")


def _check_config(obj: Any) -> None:
    try:
        json.dumps(obj.config())
    except TypeError as exc:
        _fail(f"config() is not JSON-serialisable: {exc}")


# ====================================================================== simulator
def simulator_checks(sim: Any, *, n_random: int = 2, seed: int = 0, label: str | None = None) -> list[Check]:
    """The Simulator contract, as named checks; ``sim`` is a simulator or a zero-argument factory of one."""
    shared = _Shared()

    def built() -> Any:
        obj = _resolve(sim)
        s = obj
        if _is_factory(obj, "simulate"):
            try:
                s = obj()
            except Exception as exc:  # noqa: BLE001
                _fail(f"the factory raised {type(exc).__name__}: {exc} (it must build the simulator from its defaults)")
        _check_members(s, ("name", "n_params", "cup_range", "default_cup", "cup_position", "simulate", "config",
                           "initial_parameters", "parameter_bounds"), Simulator)
        return s

    def get(caller: str) -> Any:
        """The simulator, built once: a failure to build it or a missing member is ``members``'s."""
        return shared.get("members", built, caller)

    def members() -> None:
        get("members")

    def config() -> None:
        _check_config(get("config"))

    def cups() -> None:
        s = get("cups")
        low, high = (float(x) for x in s.cup_range)
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            _fail(f"cup_range {s.cup_range!r} must be finite (low, high) with low <= high")
        if not low <= s.default_cup <= high:
            _fail(f"default_cup {s.default_cup} lies outside cup_range {s.cup_range}")
        for d in (low, s.default_cup, high):
            cup = np.asarray(s.cup_position(d), dtype=float)
            if cup.shape != (3,) or not np.all(np.isfinite(cup)):
                _fail(f"cup_position({d}) must give 3 finite numbers, got {cup!r}")
            if abs(cup[1] - d) > 1e-9:
                _fail(f"cup_position(d)[1] must equal the distance d (y is the distance): {cup[1]} for {d}")

    def bounds() -> None:
        s = get("bounds")
        lo, hi = (np.asarray(b, dtype=float) for b in s.parameter_bounds())
        if not (lo.shape == hi.shape == (s.n_params,) and np.all(lo <= hi)):
            _fail(f"parameter_bounds must be two ({s.n_params},) arrays with low <= high, got {lo.shape}, {hi.shape}")
        p = np.asarray(s.initial_parameters(np.random.default_rng(seed)), dtype=float)
        if p.shape != (s.n_params,):
            _fail(f"initial_parameters gave shape {p.shape}, expected ({s.n_params},)")
        if not np.all((p >= lo) & (p <= hi)):
            _fail("initial_parameters lie outside parameter_bounds; a learner clipping them would not start there")

    def simulate() -> None:
        s = get("simulate")
        rng = np.random.default_rng(seed)
        cup = np.asarray(s.cup_position(s.default_cup), dtype=float)
        for _ in range(n_random):
            p = np.asarray(s.initial_parameters(rng), dtype=float)
            a, b = s.simulate(p, cup), s.simulate(p, cup)
            if not isinstance(a, Rollout):
                _fail(f"simulate must return a beerpong_core.rollout.Rollout, got {type(a).__name__}")
            if a != b:
                _fail("simulate is not deterministic: equal inputs gave different rollouts")
            if a.status not in STATUSES:
                _fail(f"status {a.status!r} is not one of {STATUSES}")
            if not np.array_equal(a.parameters, p):
                _fail("the rollout must record the parameters it simulated")
            if not np.allclose(a.cup_position, cup):
                _fail("the rollout must record the cup it was thrown at")
            if not 0.0 <= a.reward <= 1.0:
                _fail(f"reward must lie in [0, 1], got {a.reward}")
            if not all(b_.time >= a.release_time - 1e-9 for b_ in a.bounces):
                _fail("bounces must come after the release")

    def bad_parameters() -> None:
        s = get("bad_parameters")
        cup = s.cup_position(s.default_cup)
        for bad in (np.full(s.n_params, np.nan), np.full(s.n_params, np.inf), np.zeros(s.n_params + 1)):
            try:
                r = s.simulate(bad, cup)
            except Exception as exc:  # noqa: BLE001 - the contract is not to raise
                _fail(f"simulate raised {type(exc).__name__} for bad parameters; return status invalid_parameters")
            if not (r.status == "invalid_parameters" and r.reward == 0.0):
                _fail(f"bad parameters must give status invalid_parameters and reward 0, got {r.status!r}, {r.reward}")

    def task() -> None:
        from .task import Task, task_of

        s = get("task")
        t = task_of(s)
        assert isinstance(t, Task)
        if t.n_params != s.n_params:
            _fail(f"task().n_params {t.n_params} differs from n_params {s.n_params}")
        lo, hi = (np.asarray(b, dtype=float) for b in s.parameter_bounds())
        if not (np.array_equal(t.bounds[0], lo) and np.array_equal(t.bounds[1], hi)):
            _fail("task().bounds differ from parameter_bounds()")
        if tuple(t.cup_range) != tuple(float(x) for x in s.cup_range) or t.default_cup != s.default_cup:
            _fail("task()'s cup_range / default_cup differ from the simulator's")
        if len(set(t.parameter_names)) != t.n_params:
            _fail("task().parameter_names must be n_params distinct names")
        json.dumps(t.to_dict())

    label = label or getattr(_resolve(sim), "name", None) or type(sim).__name__
    return [Check("simulator", str(label), f.__name__, f)
            for f in (members, config, cups, bounds, simulate, bad_parameters, task)]


def check_simulator(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """Run every simulator check on ``sim`` (an object, or a factory of one)."""
    for check in simulator_checks(sim, n_random=n_random, seed=seed):
        check()


# ======================================================================= scenario
def scenario_checks(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                    n: int = 200, label: str | None = None) -> list[Check]:
    """The Scenario contract as named checks; ``scenario`` is a factory (class) or a ready object.

    A factory is called as the experiment calls it: ``factory(cup=..., cup_range=..., seed=...)``.
    """
    cup = float(np.mean(cup_range)) if cup is None else cup
    state: dict[str, Any] = {}
    shared = _Shared()
    target = _resolve(scenario)
    is_factory = _is_factory(target, "cup_distance")

    def make(seed: int) -> Any:
        if not is_factory:
            return target
        if seed not in state:
            try:
                state[seed] = target(cup=cup, cup_range=tuple(cup_range), seed=seed)
            except TypeError as exc:
                _fail(f"the factory must accept cup=, cup_range= and seed= keywords: {exc}")
        return state[seed]

    def built() -> Any:
        s = make(0)
        _check_members(s, ("name", "cup_distance", "config"), Scenario)
        return s

    def get(caller: str, seed: int = 0) -> Any:
        """The scenario of ``seed``; the first one built, and its members, are ``members``'s to report."""
        shared.get("members", built, caller)
        return make(seed)

    def members() -> None:
        get("members")

    def options() -> None:
        declared = getattr(target, "options", {}) or {}
        if not isinstance(declared, typing.Mapping):
            _fail(f"options must map option names to types, got {type(declared).__name__}")
        if is_factory:
            sig = inspect.signature(target)
            accepts_any = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
            missing = [k for k in declared if k not in sig.parameters and not accepts_any]
            if missing:
                _fail(f"declared options {missing} are not keyword arguments of the factory")

    def pure() -> None:
        s = get("pure")
        first = [s.cup_distance(k) for k in range(n)]
        again = [s.cup_distance(k) for k in reversed(range(n))][::-1]
        if first != again:
            _fail("cup_distance(k) must be a pure function of k (asked in another order, it gave other cups)")

    def in_range() -> None:
        low, high = cup_range
        for seed in (0, 1, 2) if is_factory else (0,):
            s = get("in_range", seed)
            for k in range(n):
                d = s.cup_distance(k)
                if not (isinstance(d, (int, float, np.floating)) and math.isfinite(d) and low - 1e-9 <= d <= high + 1e-9):
                    _fail(f"cup_distance({k}) = {d!r} m lies outside the simulator's cup range [{low}, {high}] m")

    def config() -> None:
        _check_config(get("config"))

    label = label or getattr(target, "name", None) or type(target).__name__
    return [Check("scenario", str(label), f.__name__, f) for f in (members, options, pure, in_range, config)]


def check_scenario(scenario: Any, n: int = 200, *, cup_range: tuple[float, float] = (2.0, 3.7)) -> None:
    """Run every scenario check on ``scenario`` (a factory or an object)."""
    for check in scenario_checks(scenario, cup_range=cup_range, n=n):
        check()


# ======================================================================= learner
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
        from .errors import ConfigError

        low, high = self.cup_range
        if not (math.isfinite(distance) and low - 1e-9 <= distance <= high + 1e-9):
            raise ConfigError(f"cup distance {distance!r} m is outside the line's range [{low}, {high}] m",
                              f"choose a cup distance between {low} and {high} m")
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


def _init_keywords(cls: type) -> list[inspect.Parameter]:
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return [p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def _fits(value: Any, kind: Any) -> bool:
    from .experiment import _fits as fits

    return fits(value, kind)


def learner_checks(cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0, label: str | None = None) -> list[Check]:
    """The Learner contract as named checks, run on a :class:`LineSimulator`; ``cls`` is the class (or a :class:`Lazy`)."""
    from .learner import CAPABILITIES

    state: dict[str, Any] = {}

    def klass() -> type:
        if "cls" not in state:
            state["cls"] = _resolve(cls)
        return state["cls"]

    def sim() -> LineSimulator:
        return LineSimulator()

    shared = _Shared()

    def construct() -> Any:
        c = klass()
        try:
            return c()
        except Exception as exc:  # noqa: BLE001
            _fail(f"{c.__name__}() with every hyperparameter at its default (as bp learn builds it) raised "
                  f"{type(exc).__name__}: {exc}")

    def fresh(caller: str, seed_: int = seed):
        """A new learner, set up on a LineSimulator; building one with the defaults is ``get_params``'s to report."""
        from .experiment import setup_learner

        shared.get("get_params", construct, caller)
        lr = klass()()
        setup_learner(lr, sim(), seed_)
        return lr

    def has_name() -> None:
        name = getattr(klass(), "name", None)
        if not (isinstance(name, str) and name):
            _fail(f"{klass().__name__} has no 'name' (a class attribute: the registered name, e.g. name = \"mine\")")

    def hyperparameters() -> None:
        c = klass()
        if not hasattr(c, "hyperparameters"):
            _fail(f"{c.__name__} has no 'hyperparameters' (name -> type); subclass beerpong_core.learner.BaseLearner "
                  "to have it read from __init__")
        declared = dict(c.hyperparameters)
        keywords = _init_keywords(c)
        names = {p.name for p in keywords}
        if set(declared) != names:
            _fail(f"hyperparameters {sorted(declared)} must name exactly the __init__ keyword arguments {sorted(names)}")
        for p in keywords:
            if p.default is inspect.Parameter.empty:
                _fail(f"hyperparameter {p.name} needs a default (bp learn builds the learner with none given)")
            if not _fits(p.default, declared[p.name]):
                _fail(f"hyperparameter {p.name} is declared {getattr(declared[p.name], '__name__', declared[p.name])} "
                      f"but defaults to {p.default!r}")

    def get_params() -> None:
        c = klass()
        lr = shared.get("get_params", construct, "get_params")
        _check_members(lr, ("name", "hyperparameters", "setup", "warm_start", "ask", "tell", "get_params"), Learner,
                       check_name=False)  # has_name checks the name
        expected = {p.name: p.default for p in _init_keywords(c)}
        if lr.get_params() != expected:
            _fail(f"get_params() must return the __init__ values {expected}, got {lr.get_params()}")
        again = c(**lr.get_params())
        if again.get_params() != lr.get_params():
            _fail("cls(**get_params()).get_params() must give the same values")

    def capabilities() -> None:
        c = klass()
        caps = set(getattr(c, "capabilities", ()) or ())
        unknown = caps - set(CAPABILITIES)
        if unknown:
            _fail(f"unknown capabilities {sorted(unknown)}; known: {list(CAPABILITIES)}")
        if "model_file" in caps and not callable(getattr(c, "load_model", None)):
            _fail("declares 'model_file' but has no load_model(path)")

    def whole_run() -> tuple[list[np.ndarray], Any]:
        from .task import task_of

        s = sim()
        lr = fresh("ask_tell")
        lo, hi = s.parameter_bounds()
        names = task_of(s).parameter_names
        asked, done = [], 0
        cup = s.cup_position(s.default_cup)
        while done < n_rollouts:
            try:
                batch = np.asarray(lr.ask(cup))
            except Exception as exc:  # noqa: BLE001
                _fail(f"ask raised {type(exc).__name__}: {exc} after {done} rollouts")
            if batch.ndim != 2 or batch.shape[1] != s.n_params or batch.shape[0] < 1:
                _fail(f"ask must return (n_batch >= 1, n_params={s.n_params}), got shape {batch.shape} "
                      f"after {done} rollouts")
            if not np.all(np.isfinite(batch)):
                _fail(f"ask returned non-finite parameters after {done} rollouts")
            outside = (batch < lo - 1e-9) | (batch > hi + 1e-9)  # (n_batch, n_params)
            if np.any(outside):
                row, i = (int(x) for x in np.argwhere(outside)[0])
                name = f" ({names[i]})" if names[i] != f"p{i}" else ""  # the simulator's name, if it has one
                more = f" (and {int(outside.sum()) - 1} more values)" if outside.sum() > 1 else ""
                _fail(f"ask proposed parameter {i}{name} = {batch[row, i]:.6g} after {done} rollouts, outside "
                      f"[{lo[i]:g}, {hi[i]:g}]{more}; clip proposals with BaseLearner.clip() (np.clip to the bounds "
                      "setup received)")
            try:
                lr.tell([s.simulate(p, cup) for p in batch])
            except Exception as exc:  # noqa: BLE001
                _fail(f"tell raised {type(exc).__name__}: {exc} when told the whole batch of {len(batch)}, after "
                      f"{done} rollouts")
            asked.append(batch)
            done += len(batch)
        return asked, lr

    def run(caller: str) -> tuple[list[np.ndarray], Any]:
        """The 40-rollout run every later check uses, made once: its failure is ``ask_tell``'s to report."""
        return shared.get("ask_tell", whole_run, caller)

    def ask_tell() -> None:
        run("ask_tell")

    def batch_size() -> None:
        from .experiment import batch_size_of

        asked, lr = run("batch_size")
        declared = batch_size_of(lr)
        sizes = sorted({len(b) for b in asked})
        if sizes != [declared]:
            _fail(f"batch_size is {declared} but ask returned batches of {sizes} (bp learn --updates counts on it)")

    def reproducible() -> None:
        first, _ = run("reproducible")
        again, other = fresh("reproducible", seed), fresh("reproducible", seed + 1000)
        s = sim()
        cup = s.cup_position(s.default_cup)
        same = True
        for i, batch in enumerate(first):
            b = np.asarray(again.ask(cup))
            if not np.array_equal(b, batch):
                _fail(f"the same seed must give the same proposals (batch {i} differs)")
            again.tell([s.simulate(p, cup) for p in b])
            if i < 3:  # a few batches of another seed
                o = np.asarray(other.ask(cup))
                same = same and np.array_equal(o, batch)
                other.tell([s.simulate(p, cup) for p in o])
        if same:
            _fail("a different seed gave the same first proposals: is the seed passed to setup used?")

    def learned_state() -> None:
        _, fitted = run("learned_state")
        c = klass()
        before = set(vars(c()))
        new = set(vars(fitted)) - before
        bad = [n for n in new if not n.startswith("_") and not n.endswith("_")]
        if bad:
            _fail(f"learned state must live in attributes ending in '_' (set by setup): {sorted(bad)}")

    def prefixes() -> None:
        s = sim()
        lr = fresh("tell_prefix")
        cup = s.cup_position(s.default_cup)
        for _ in range(3):
            batch = np.asarray(lr.ask(cup))
            cut = batch[: max(1, len(batch) // 2)]
            try:
                lr.tell([s.simulate(p, cup) for p in cut])  # the run's budget ended inside the batch
            except Exception as exc:  # noqa: BLE001
                _fail(f"tell may receive a prefix of the batch (a run stopped by Ctrl-C tells the rollouts that "
                      f"finished): {type(lr).__name__} raised {type(exc).__name__}: {exc} (told {len(cut)} of the "
                      f"{len(batch)} rollouts it asked for)")
        batch = np.asarray(lr.ask(cup))
        if batch.ndim != 2 or not np.all(np.isfinite(batch)):
            _fail("after tell() of a prefix of the batch, ask() must still propose finite parameters")

    def tell_prefix() -> None:
        run("tell_prefix")
        shared.get("tell_prefix", prefixes, "tell_prefix")

    def warm_start() -> None:
        run("warm_start")
        s = sim()
        lr = fresh("warm_start")
        caps = set(getattr(klass(), "capabilities", ()) or ())
        stored = [s.simulate(s.initial_parameters(np.random.default_rng(k)), s.cup_position(d))
                  for k, d in enumerate((2.2, 2.5, 3.3, 3.6))]
        lr.warm_start(stored)
        cup = s.cup_position(2.9)
        batch = np.asarray(lr.ask(cup))
        if batch.ndim != 2 or not np.all(np.isfinite(batch)):
            _fail("after warm_start() with rollouts at other cups, ask() must propose finite parameters")
        if "warm_start" in caps:
            lr.tell([s.simulate(p, cup) for p in batch])

    def learning_loop() -> None:
        from .learning import run_learning
        from .scenarios import ShiftingScenario

        run("learning_loop")
        shared.get("tell_prefix", prefixes, "learning_loop")  # the loop's last batch is cut: a prefix again
        s = sim()
        lr = fresh("learning_loop")
        told: list[list[Rollout]] = []
        asked: list[tuple[np.ndarray, int]] = []
        original_ask, original_tell = lr.ask, lr.tell

        def ask(cup_position):
            batch = original_ask(cup_position)
            asked.append((np.asarray(cup_position, dtype=float), len(batch)))
            return batch

        def tell(rollouts):
            told.append(list(rollouts))
            return original_tell(rollouts)

        lr.ask, lr.tell = ask, tell
        n = 23  # not a multiple of the common batch sizes: the last batch is cut
        result = run_learning(s, lr, ShiftingScenario(cup_range=s.cup_range, every=3, seed=1), n_rollouts=n)
        if sum(len(t) for t in told) != len(result.rollouts) or len(result.rollouts) != n:
            _fail(f"every evaluated rollout must be told: {len(result.rollouts)} evaluated, "
                  f"{sum(len(t) for t in told)} told")
        for (cup, _), batch in zip(asked, told):
            if not all(np.array_equal(r.cup_position, cup) for r in batch):
                _fail("a batch must be thrown at the one cup it was asked for")

    label = label or getattr(_resolve(cls), "name", None) or getattr(_resolve(cls), "__name__", "?")
    return [Check("learner", str(label), f.__name__, f)
            for f in (has_name, hyperparameters, get_params, capabilities, ask_tell, batch_size, reproducible,
                      learned_state, tell_prefix, warm_start, learning_loop)]


def check_learner(cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0, n_rounds: int | None = None) -> None:
    """Run every learner check on the class ``cls`` (``n_rounds``, of beerpong 0.1, is deprecated: use ``n_rollouts``)."""
    if n_rounds is not None:
        import warnings

        warnings.warn("check_learner(n_rounds=...) is deprecated: the checks run n_rollouts rollouts (default 40, "
                      "past an initial design)", DeprecationWarning, stacklevel=2)
    for check in learner_checks(cls, n_rollouts=n_rollouts, seed=seed):
        check()


# ======================================================================= plugins
def registry_checks(registry: Any = None, *, kinds: Sequence[str] = ("simulators", "learners", "scenarios")) -> list[Check]:
    """Every check on every registered plugin (what ``bp plugins --check`` runs).

    A registered factory that does not resolve (a :class:`~beerpong_core.plugins.Lazy`
    naming a missing module or class) gives one failing ``resolves`` check.
    """
    from .plugins import get_registry

    reg = get_registry() if registry is None else registry
    out: list[Check] = []
    cup_range: tuple[float, float] = (2.0, 3.7)
    for kind in kinds:
        for name, entry in sorted(reg.of(kind).items()):
            label = name

            def resolves(entry=entry) -> None:
                _resolve(entry.factory)

            try:
                _resolve(entry.factory)
            except Exception:  # noqa: BLE001 - reported by the check itself
                out.append(Check(kind[:-1], label, "resolves", lambda entry=entry: _resolve_or_fail(entry)))
                continue
            out.append(Check(kind[:-1], label, "resolves", resolves))
            if kind == "simulators":
                out += simulator_checks(entry.factory, label=label)
            elif kind == "learners":
                out += learner_checks(entry.factory, label=label)
            else:
                out += scenario_checks(entry.factory, cup_range=cup_range, label=label)
    return out


def _resolve_or_fail(entry: Any) -> None:
    try:
        _resolve(entry.factory)
    except Exception as exc:  # noqa: BLE001
        _fail(f"its registered factory {entry.factory!r} does not import: {type(exc).__name__}: {exc}")


def parametrize_with_checks(learners: Iterable[Any] = (), simulators: Iterable[Any] = (),
                            scenarios: Iterable[Any] = (), *, cup_range: tuple[float, float] = (2.0, 3.7)):
    """A ``pytest.mark.parametrize`` over every check of the given plugins (one test each, named by check).

    ``learners``: classes; ``simulators``: objects or factories; ``scenarios``: factories or objects.
    """
    import pytest

    checks: list[Check] = []
    for cls in learners:
        checks += learner_checks(cls)
    for sim in simulators:
        checks += simulator_checks(sim)
    for sc in scenarios:
        checks += scenario_checks(sc, cup_range=cup_range)
    return pytest.mark.parametrize("check", checks, ids=[c.id for c in checks])


# ============================================================= CLI test helpers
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
