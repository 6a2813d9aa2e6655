"""The conformance kit for plugin authors (like scikit-learn's ``check_estimator`` and gymnasium's ``check_env``).

In a plugin's own test file, three lines run every check, one pytest test each::

    from beerpong_core.testing import parametrize_with_checks

    @parametrize_with_checks(learners=[MyLearner], scenarios=[MyScenario], simulators=[MySimulator])
    def test_conformance(check):
        check()

Or call a whole group at once: ``check_learner(MyLearner)``,
``check_simulator(MySimulator())``, ``check_scenario(MyScenario, cup_range=(2, 3.7))``;
or one check alone: every check is a top-level function, listed below
(``check_learner_tell_prefix(MyLearner)``).  The functions of one kind take the
same arguments, so ``for check in LEARNER_CHECKS: check(MyLearner)`` runs them
one by one.  ``bp plugins --check`` runs the same checks on every
installed plugin and prints a line per check; beerpong's own suite runs them on
every registered plugin (``tests/test_conformance.py``).

A failed check raises :class:`AssertionError` naming the plugin, the check
and the missing member or the broken contract (an exception the plugin's
own code raised becomes one too, chained to it).  One fault fails one check:
the checks that build on another one's work (the built simulator or
scenario, owned by ``members``; the learner built with its defaults, owned
by ``get_params``; the 40-rollout run, owned by ``ask_tell``; a prefix told,
owned by ``tell_prefix``) raise :class:`CheckSkipped` ("skipped: depends on
ask_tell, which failed") when it failed, which pytest reports as a skip and
``bp plugins --check`` as ``skip``.  Called alone, a check does that work
itself; the groups (``learner_checks``, ``parametrize_with_checks``,
``bp plugins --check``) do it once per plugin for all of its checks.

The checks, each a function of the plugin alone.  Learners, on a
:class:`LineSimulator`, each ``check_learner_*(learner_cls, *, n_rollouts=40, seed=0)``:

* ``check_learner_has_name``: a ``name`` class attribute, a non-empty str.
* ``check_learner_hyperparameters``: ``hyperparameters`` names exactly the
  ``__init__`` keywords, each with a default of the declared type.
* ``check_learner_get_params``: built with every default, it has the Learner
  members, and ``get_params()`` returns the ``__init__`` values, which build it again.
* ``check_learner_capabilities``: only known ``capabilities``; ``model_file``
  comes with ``load_model``.
* ``check_learner_ask_tell``: for 40 rollouts (past any initial design, into
  the planning), ``ask`` returns finite ``(n_batch >= 1, n_params)`` within the
  bounds and ``tell`` takes the whole batch.
* ``check_learner_batch_size``: every batch of that run has ``batch_size`` rows.
* ``check_learner_reproducible``: the same seed gives the same proposals,
  another seed others.
* ``check_learner_learned_state``: learned state lives in attributes ending ``_``.
* ``check_learner_tell_prefix``: ``tell`` accepts a prefix of the batch, and
  ``ask`` goes on.
* ``check_learner_warm_start``: after ``warm_start`` with rollouts from other
  cups, ``ask`` proposes finite parameters.
* ``check_learner_learning_loop``: in the learning loop under a moving cup, one
  cup per batch and every rollout told.

Simulators, each ``check_simulator_*(sim, *, n_random=2, seed=0)``, ``sim`` an
object or a zero-argument factory of one:

* ``check_simulator_members``: it builds, and has the protocol's members, its
  methods as methods.
* ``check_simulator_config``: ``config()`` is JSON-serialisable.
* ``check_simulator_cups``: the cup range, the default cup inside it, and
  ``cup_position`` (3 finite numbers, ``y`` the distance).
* ``check_simulator_bounds``: ``parameter_bounds``, and ``initial_parameters``
  within them.
* ``check_simulator_simulate``: deterministic, a
  :class:`~beerpong_core.rollout.Rollout` recording what was simulated, a known
  status, reward in [0, 1], bounces after the release.
* ``check_simulator_bad_parameters``: NaN, infinite or mis-shaped parameters
  give ``invalid_parameters`` and reward 0 instead of raising.
* ``check_simulator_task``: a ``task()`` consistent with the rest.

Scenarios, each ``check_scenario_*(scenario, *, cup_range=(2.0, 3.7), cup=None,
n=200)``, ``scenario`` a factory (class) or a ready object:

* ``check_scenario_members``: the factory takes ``cup``, ``cup_range`` and
  ``seed``; the protocol's members and a ``name``.
* ``check_scenario_options``: declared ``options`` map names to types, each a
  keyword of the factory.
* ``check_scenario_pure``: ``cup_distance`` is a pure function of ``k``.
* ``check_scenario_in_range``: ``cup_distance(k)`` lies inside the simulator's
  cup range.
* ``check_scenario_config``: ``config()`` is JSON-serialisable.

Registered plugins: ``check_entry_resolves(entry)``, the factory of a registry
:class:`~beerpong_core.plugins.Entry` (a ``Lazy``) imports.

:data:`LEARNER_CHECKS`, :data:`SIMULATOR_CHECKS` and :data:`SCENARIO_CHECKS`
hold them in the order the groups run them.  A check reports under the name
after its kind (``check_learner_ask_tell`` as ``ask_tell``).
"""

from __future__ import annotations

import inspect
import json
import math
import typing
import unittest
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any, ClassVar

import numpy as np

from .plugins import resolve
from .protocols import Learner, Scenario, Simulator
from .rollout import STATUSES, Bounce, Rollout

__all__ = [
    "Check", "CheckSkipped", "LineSimulator", "LEARNER_ROLLOUTS", "registered",
    # the groups
    "check_simulator", "check_learner", "check_scenario", "learner_checks", "simulator_checks", "scenario_checks",
    "registry_checks", "parametrize_with_checks", "LEARNER_CHECKS", "SIMULATOR_CHECKS", "SCENARIO_CHECKS",
    # the checks, one by one
    "check_learner_has_name", "check_learner_hyperparameters", "check_learner_get_params",
    "check_learner_capabilities", "check_learner_ask_tell", "check_learner_batch_size",
    "check_learner_reproducible", "check_learner_learned_state", "check_learner_tell_prefix",
    "check_learner_warm_start", "check_learner_learning_loop",
    "check_simulator_members", "check_simulator_config", "check_simulator_cups", "check_simulator_bounds",
    "check_simulator_simulate", "check_simulator_bad_parameters", "check_simulator_task",
    "check_scenario_members", "check_scenario_options", "check_scenario_pure", "check_scenario_in_range",
    "check_scenario_config",
    "check_entry_resolves",
    # for testing bp commands
    "assert_user_error", "last_json",
]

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
        with _reporting(self.kind, self.plugin, self.name):
            self.run()


class CheckSkipped(unittest.SkipTest):
    """A check not run because one it depends on failed (that one reports the fault; pytest shows this one as
    skipped, ``bp plugins --check`` as ``skip``)."""


@contextmanager
def _reporting(kind: str, plugin: str, name: str) -> Iterator[None]:
    """What the block raises, as check ``name`` of ``plugin`` reports it: ``learner 'x' fails ask_tell: ...``.

    An :class:`AssertionError` or :class:`CheckSkipped` reported already (by the check function a
    :class:`Check` runs) passes unchanged; any other exception, the plugin's own, becomes an
    ``AssertionError`` chained to it.
    """
    try:
        yield
    except CheckSkipped as exc:
        if getattr(exc, "check_id", None) is not None:
            raise
        raise _reported(CheckSkipped(f"{kind} {plugin!r} skips {name}: skipped: {exc}"), kind, plugin, name) from None
    except AssertionError as exc:
        if getattr(exc, "check_id", None) is not None:
            raise
        raise _reported(AssertionError(f"{kind} {plugin!r} fails {name}: {exc}"), kind, plugin, name) from None
    except Exception as exc:  # the plugin's own code raised: a failure of this check, the traceback kept
        raise _reported(AssertionError(f"{kind} {plugin!r} fails {name}: {type(exc).__name__}: {exc}"),
                        kind, plugin, name) from exc


def _reported(exc: Exception, kind: str, plugin: str, name: str) -> Exception:
    exc.check_id = f"{kind}:{plugin}:{name}"  # type: ignore[attr-defined]
    return exc


@dataclass(eq=False)
class _UnderTest:
    """One plugin under test, and what several of its checks use (the built plugin, the 40-rollout run), each
    made once.

    A check function called alone makes its own; a group (``learner_checks``, ...) makes one per plugin and
    passes it to every check function of that plugin in place of the plugin, so the work is done once.  Each
    shared value is owned by one check (``members``, ``get_params``, ``ask_tell``, ...): that check reports its
    failure, and every other check needing it is skipped, "depends on ask_tell, which failed", so one fault is
    one failed check.  :meth:`checking` gives the view of one check (``check``), sharing ``outcomes``.
    """

    kind: ClassVar[str]
    target: Any  # the plugin as given: a class, a factory, an object or a Lazy
    label: str | None = None  # the name the checks report (default: the plugin's name)
    outcomes: dict[str, tuple[bool, Any]] = field(default_factory=dict)  # owner -> (ok, value or exception)
    check: str = ""  # the check this view runs

    @classmethod
    def of(cls, plugin: Any, **options: Any) -> Any:
        """``plugin`` itself when a group passed its shared one, else a new one (the check runs alone)."""
        return plugin if isinstance(plugin, cls) else cls(plugin, **options)

    @property
    def resolved(self) -> Any:
        return resolve(self.target)

    @property
    def plugin(self) -> str:
        if self.label:
            return self.label
        try:
            obj = self.resolved
        except Exception:  # noqa: BLE001 - the check reports it
            return repr(self.target)
        return str(getattr(obj, "name", None) or getattr(obj, "__name__", None) or type(obj).__name__)

    @contextmanager
    def checking(self, name: str) -> Iterator[Any]:
        """The view of check ``name``; what its block raises is reported as that check's."""
        with _reporting(self.kind, self.plugin, name):
            yield replace(self, check=name)

    def once(self, owner: str, compute: Callable[[], Any]) -> Any:
        """``compute()``, made once; its failure is ``owner``'s to report, and skips every other check."""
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
        if self.check == owner:
            raise value
        raise CheckSkipped(f"depends on {owner}, which failed")


def _fail(message: str) -> typing.NoReturn:
    raise AssertionError(message)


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
    name = getattr(obj, "name", None)
    if check_name and not (isinstance(name, str) and name):
        _fail(f"name must be a non-empty str, got {name!r}")


def _check_config(obj: Any) -> None:
    try:
        json.dumps(obj.config())
    except TypeError as exc:
        _fail(f"config() is not JSON-serialisable: {exc}")


def _name_of(check: Callable[..., None], kind: str) -> str:
    """The check's name, as reported: ``check_learner_ask_tell`` -> ``ask_tell``."""
    return check.__name__.removeprefix(f"check_{kind}_")


# ====================================================================== simulator
@dataclass(eq=False)
class _Simulator(_UnderTest):
    kind: ClassVar[str] = "simulator"
    n_random: int = 2
    seed: int = 0

    def built(self) -> Any:
        """The simulator, built once: a failure to build it or a missing member is ``members``'s."""
        return self.once("members", self._build)

    def _build(self) -> Any:
        obj = self.resolved
        s = obj
        if _is_factory(obj, "simulate"):
            try:
                s = obj()
            except Exception as exc:  # noqa: BLE001
                _fail(f"the factory raised {type(exc).__name__}: {exc} (it must build the simulator from its defaults)")
        _check_members(s, ("name", "n_params", "cup_range", "default_cup", "cup_position", "simulate", "config",
                           "initial_parameters", "parameter_bounds"), Simulator)
        return s


def check_simulator_members(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """A factory builds the simulator from its defaults; it has every member of
    :class:`~beerpong_core.protocols.Simulator`, its methods are methods, and ``name`` is a non-empty str."""
    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("members") as t:
        t.built()


def check_simulator_config(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """``config()`` is JSON-serialisable (the store keeps it, and a hash of it, with every run)."""
    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("config") as t:
        _check_config(t.built())


def check_simulator_cups(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """``cup_range`` is finite with low <= high, ``default_cup`` lies inside it, and ``cup_position(d)`` gives 3
    finite numbers with ``y`` equal to ``d`` (at both ends of the range and the default)."""
    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("cups") as t:
        s = t.built()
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


def check_simulator_bounds(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """``parameter_bounds()`` gives two ``(n_params,)`` arrays with low <= high, and ``initial_parameters(rng)``
    an ``(n_params,)`` point within them."""
    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("bounds") as t:
        s = t.built()
        lo, hi = (np.asarray(b, dtype=float) for b in s.parameter_bounds())
        if not (lo.shape == hi.shape == (s.n_params,) and np.all(lo <= hi)):
            _fail(f"parameter_bounds must be two ({s.n_params},) arrays with low <= high, got {lo.shape}, {hi.shape}")
        p = np.asarray(s.initial_parameters(np.random.default_rng(t.seed)), dtype=float)
        if p.shape != (s.n_params,):
            _fail(f"initial_parameters gave shape {p.shape}, expected ({s.n_params},)")
        if not np.all((p >= lo) & (p <= hi)):
            _fail("initial_parameters lie outside parameter_bounds; a learner clipping them would not start there")


def check_simulator_simulate(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """``simulate`` of ``n_random`` initial parameters at the default cup returns a
    :class:`~beerpong_core.rollout.Rollout`, the same one for the same inputs, with a known status, the
    parameters and cup it simulated, a reward in [0, 1] and bounces after the release."""
    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("simulate") as t:
        s = t.built()
        rng = np.random.default_rng(t.seed)
        cup = np.asarray(s.cup_position(s.default_cup), dtype=float)
        for _ in range(t.n_random):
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


def check_simulator_bad_parameters(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """``simulate`` of NaN, infinite or mis-shaped parameters does not raise: it returns status
    ``invalid_parameters`` and reward 0 (a learner may propose them)."""
    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("bad_parameters") as t:
        s = t.built()
        cup = s.cup_position(s.default_cup)
        for bad in (np.full(s.n_params, np.nan), np.full(s.n_params, np.inf), np.zeros(s.n_params + 1)):
            try:
                r = s.simulate(bad, cup)
            except Exception as exc:  # noqa: BLE001 - the contract is not to raise
                _fail(f"simulate raised {type(exc).__name__} for bad parameters; return status invalid_parameters")
            if not (r.status == "invalid_parameters" and r.reward == 0.0):
                _fail(f"bad parameters must give status invalid_parameters and reward 0, got {r.status!r}, {r.reward}")


def check_simulator_task(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """The simulator's :class:`~beerpong_core.task.Task` (its ``task()``, or one made of its members) agrees with
    ``n_params``, ``parameter_bounds()``, ``cup_range`` and ``default_cup``, names ``n_params`` distinct
    parameters and is JSON-serialisable.  The robot's facts are optional; those given must agree with each
    other: a policy's start posture within the chain's limits, the desired trajectory of an initial parameter
    vector finite at the control step."""
    from .task import Task, task_of

    with _Simulator.of(sim, n_random=n_random, seed=seed).checking("task") as t:
        s = t.built()
        task = task_of(s)
        assert isinstance(task, Task)
        if task.n_params != s.n_params:
            _fail(f"task().n_params {task.n_params} differs from n_params {s.n_params}")
        lo, hi = (np.asarray(b, dtype=float) for b in s.parameter_bounds())
        if not (np.array_equal(task.bounds[0], lo) and np.array_equal(task.bounds[1], hi)):
            _fail("task().bounds differ from parameter_bounds()")
        if tuple(task.cup_range) != tuple(float(x) for x in s.cup_range) or task.default_cup != s.default_cup:
            _fail("task()'s cup_range / default_cup differ from the simulator's")
        if len(set(task.parameter_names)) != task.n_params:
            _fail("task().parameter_names must be n_params distinct names")
        json.dumps(task.to_dict())
        _check_task_robot(task, s)


def _check_task_robot(task: Any, s: Any) -> None:
    """The robot's facts of a task, where given (:func:`check_simulator_task`)."""
    robot, policy = task.robot, task.policy
    if robot is not None and policy is not None:
        start = np.asarray(policy.start, dtype=float)
        if robot.lower is not None and np.any(start < np.asarray(robot.lower) - 1e-9):
            _fail(f"task().policy.start {policy.start} lies below the chain's lower limits {robot.lower}")
        if robot.upper is not None and np.any(start > np.asarray(robot.upper) + 1e-9):
            _fail(f"task().policy.start {policy.start} lies above the chain's upper limits {robot.upper}")
    if policy is not None:
        step = task.control_step or 0.01
        duration = task.episode_length or 1.0
        _, q, qd, qdd = policy.trajectory(s.initial_parameters(np.random.default_rng(0)), step, duration)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))):
            _fail("task().policy.trajectory of an initial parameter vector is not finite")


#: Every simulator check, in the order the groups run them.
SIMULATOR_CHECKS: tuple[Callable[..., None], ...] = (
    check_simulator_members, check_simulator_config, check_simulator_cups, check_simulator_bounds,
    check_simulator_simulate, check_simulator_bad_parameters, check_simulator_task)


def simulator_checks(sim: Any, *, n_random: int = 2, seed: int = 0, label: str | None = None) -> list[Check]:
    """The Simulator contract, as named checks; ``sim`` is a simulator or a zero-argument factory of one.

    The checks share one simulator, built once.
    """
    shared = _Simulator(sim, label=label, n_random=n_random, seed=seed)
    return [Check("simulator", shared.plugin, _name_of(f, "simulator"), partial(f, shared)) for f in SIMULATOR_CHECKS]


def check_simulator(sim: Any, *, n_random: int = 2, seed: int = 0) -> None:
    """Run every simulator check on ``sim`` (an object, or a factory of one)."""
    for check in simulator_checks(sim, n_random=n_random, seed=seed):
        check()


# ======================================================================= scenario
@dataclass(eq=False)
class _Scenario(_UnderTest):
    kind: ClassVar[str] = "scenario"
    cup_range: tuple[float, float] = (2.0, 3.7)
    cup: float | None = None
    n: int = 200
    made: dict[int, Any] = field(default_factory=dict)  # seed -> the scenario built with it

    @property
    def is_factory(self) -> bool:
        return _is_factory(self.resolved, "cup_distance")

    def _make(self, seed: int) -> Any:
        target = self.resolved
        if not self.is_factory:
            return target
        if seed not in self.made:
            cup = float(np.mean(self.cup_range)) if self.cup is None else self.cup
            try:
                self.made[seed] = target(cup=cup, cup_range=tuple(self.cup_range), seed=seed)
            except TypeError as exc:
                _fail(f"the factory must accept cup=, cup_range= and seed= keywords: {exc}")
        return self.made[seed]

    def _build(self) -> Any:
        s = self._make(0)
        _check_members(s, ("name", "cup_distance", "config"), Scenario)
        return s

    def built(self, seed: int = 0) -> Any:
        """The scenario of ``seed``; the first one built, and its members, are ``members``'s to report."""
        self.once("members", self._build)
        return self._make(seed)


def check_scenario_members(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                           n: int = 200) -> None:
    """A factory accepts the keywords the experiment passes, ``factory(cup=..., cup_range=..., seed=...)``; the
    scenario has every member of :class:`~beerpong_core.protocols.Scenario` and a non-empty str ``name``."""
    with _Scenario.of(scenario, cup_range=cup_range, cup=cup, n=n).checking("members") as t:
        t.built()


def check_scenario_options(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                           n: int = 200) -> None:
    """The declared ``options`` (what ``--scenario-set`` accepts) map names to types, and each is a keyword
    argument of the factory."""
    with _Scenario.of(scenario, cup_range=cup_range, cup=cup, n=n).checking("options") as t:
        target = t.resolved
        declared = getattr(target, "options", {}) or {}
        if not isinstance(declared, typing.Mapping):
            _fail(f"options must map option names to types, got {type(declared).__name__}")
        if t.is_factory:
            sig = inspect.signature(target)
            accepts_any = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
            missing = [k for k in declared if k not in sig.parameters and not accepts_any]
            if missing:
                _fail(f"declared options {missing} are not keyword arguments of the factory")


def check_scenario_pure(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                        n: int = 200) -> None:
    """``cup_distance(k)`` is a pure function of ``k``: asked for ``k < n`` in reverse order, it gives the same
    cups (a run can be replayed)."""
    with _Scenario.of(scenario, cup_range=cup_range, cup=cup, n=n).checking("pure") as t:
        s = t.built()
        first = [s.cup_distance(k) for k in range(t.n)]
        again = [s.cup_distance(k) for k in reversed(range(t.n))][::-1]
        if first != again:
            _fail("cup_distance(k) must be a pure function of k (asked in another order, it gave other cups)")


def check_scenario_in_range(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                            n: int = 200) -> None:
    """``cup_distance(k)`` for ``k < n`` is a finite number inside ``cup_range`` (the simulator's), for seeds 0,
    1 and 2 of a factory."""
    with _Scenario.of(scenario, cup_range=cup_range, cup=cup, n=n).checking("in_range") as t:
        low, high = t.cup_range
        for seed in (0, 1, 2) if t.is_factory else (0,):
            s = t.built(seed)
            for k in range(t.n):
                d = s.cup_distance(k)
                if not (isinstance(d, (int, float, np.floating)) and math.isfinite(d)
                        and low - 1e-9 <= d <= high + 1e-9):
                    _fail(f"cup_distance({k}) = {d!r} m lies outside the simulator's cup range [{low}, {high}] m")


def check_scenario_config(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                          n: int = 200) -> None:
    """``config()`` is JSON-serialisable (it is stored with the run)."""
    with _Scenario.of(scenario, cup_range=cup_range, cup=cup, n=n).checking("config") as t:
        _check_config(t.built())


#: Every scenario check, in the order the groups run them.
SCENARIO_CHECKS: tuple[Callable[..., None], ...] = (
    check_scenario_members, check_scenario_options, check_scenario_pure, check_scenario_in_range,
    check_scenario_config)


def scenario_checks(scenario: Any, *, cup_range: tuple[float, float] = (2.0, 3.7), cup: float | None = None,
                    n: int = 200, label: str | None = None) -> list[Check]:
    """The Scenario contract as named checks; ``scenario`` is a factory (class) or a ready object.

    A factory is called as the experiment calls it: ``factory(cup=..., cup_range=..., seed=...)``, once per
    seed for all the checks.
    """
    shared = _Scenario(scenario, label=label, cup_range=cup_range, cup=cup, n=n)
    return [Check("scenario", shared.plugin, _name_of(f, "scenario"), partial(f, shared)) for f in SCENARIO_CHECKS]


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
        bounces = (Bounce(0.5, np.array([0.0, 0.5 * (d2 + 0.5), 0.82]), "table"),
                   Bounce(0.9, np.array([0.0, d2, 0.82]), "table"))
        reward = math.exp(-((d2 - t) ** 2) / (2 * self.width**2))
        return Rollout(parameters=p, cup_position=cup_position, reward=reward, bounces=bounces,
                       success=abs(d2 - t) < 0.02, release_time=0.1, release_position=np.array([0.0, 0.0, 1.0]),
                       release_velocity=np.array([0.0, 3.0, 1.0]), final_position=np.array([0.0, d2, 0.82]),
                       end_time=1.0)


def _init_keywords(cls: type) -> list[inspect.Parameter]:
    params = list(inspect.signature(typing.cast(Any, cls).__init__).parameters.values())[1:]
    return [p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def _fits(value: Any, kind: Any) -> bool:
    from .settings import _fits as fits

    return fits(value, kind)


@dataclass(eq=False)
class _Learner(_UnderTest):
    kind: ClassVar[str] = "learner"
    n_rollouts: int = LEARNER_ROLLOUTS
    seed: int = 0

    @property
    def cls(self) -> type:
        return self.resolved

    def built(self) -> Any:
        """The learner built with every default (as ``bp learn`` builds it): ``get_params``'s to report."""
        return self.once("get_params", self._construct)

    def _construct(self) -> Any:
        c = self.cls
        try:
            return c()
        except Exception as exc:  # noqa: BLE001
            _fail(f"{c.__name__}() with every hyperparameter at its default (as bp learn builds it) raised "
                  f"{type(exc).__name__}: {exc}")

    def fresh(self, seed: int | None = None) -> Any:
        """A new learner, set up on a LineSimulator (with ``seed``, default the checks' seed)."""
        from .experiment import setup_learner

        self.built()
        lr = self.cls()
        setup_learner(lr, LineSimulator(), self.seed if seed is None else seed)
        return lr

    def run(self) -> tuple[list[np.ndarray], Any]:
        """The ``n_rollouts`` run every later check uses, made once: its failure is ``ask_tell``'s to report."""
        return self.once("ask_tell", self._whole_run)

    def told_prefixes(self) -> None:
        """A prefix of the batch told, three times: its failure is ``tell_prefix``'s to report."""
        self.once("tell_prefix", self._prefixes)

    def _whole_run(self) -> tuple[list[np.ndarray], Any]:
        from .task import task_of

        s = LineSimulator()
        lr = self.fresh()
        lo, hi = s.parameter_bounds()
        names = task_of(s).parameter_names
        asked, done = [], 0
        cup = s.cup_position(s.default_cup)
        while done < self.n_rollouts:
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

    def _prefixes(self) -> None:
        s = LineSimulator()
        lr = self.fresh()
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


def check_learner_has_name(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """The class has a ``name``, a non-empty str class attribute: the name it is registered under."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("has_name") as t:
        name = getattr(t.cls, "name", None)
        if not (isinstance(name, str) and name):
            _fail(f"{t.cls.__name__} has no 'name' (a class attribute: the registered name, e.g. name = \"mine\")")


def check_learner_hyperparameters(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """``hyperparameters`` (name -> type) names exactly the keyword arguments of ``__init__``, and each has a
    default of its declared type (``bp learn`` builds the learner with none given, ``--set`` checks the type)."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("hyperparameters") as t:
        c = t.cls
        if not hasattr(c, "hyperparameters"):
            _fail(f"{c.__name__} has no 'hyperparameters' (name -> type); subclass beerpong_core.learner.BaseLearner "
                  "to have it read from __init__")
        declared = dict(c.hyperparameters)
        keywords = _init_keywords(c)
        names = {p.name for p in keywords}
        if set(declared) != names:
            _fail(f"hyperparameters {sorted(declared)} must name exactly the __init__ keyword arguments "
                  f"{sorted(names)}")
        for p in keywords:
            if p.default is inspect.Parameter.empty:
                _fail(f"hyperparameter {p.name} needs a default (bp learn builds the learner with none given)")
            if not _fits(p.default, declared[p.name]):
                _fail(f"hyperparameter {p.name} is declared {getattr(declared[p.name], '__name__', declared[p.name])} "
                      f"but defaults to {p.default!r}")


def check_learner_get_params(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """``cls()`` builds the learner with every default; it has every member of
    :class:`~beerpong_core.protocols.Learner`; ``get_params()`` returns the ``__init__`` values, and
    ``cls(**get_params())`` gives the same ones."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("get_params") as t:
        c = t.cls
        lr = t.built()
        _check_members(lr, ("name", "hyperparameters", "setup", "warm_start", "ask", "tell", "get_params"), Learner,
                       check_name=False)  # has_name checks the name
        expected = {p.name: p.default for p in _init_keywords(c)}
        if lr.get_params() != expected:
            _fail(f"get_params() must return the __init__ values {expected}, got {lr.get_params()}")
        again = c(**lr.get_params())
        if again.get_params() != lr.get_params():
            _fail("cls(**get_params()).get_params() must give the same values")


def check_learner_capabilities(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """Every declared ``capabilities`` entry is one of :data:`beerpong_core.learner.CAPABILITIES`, and
    ``"model_file"`` comes with a ``load_model(path)``."""
    from .learner import CAPABILITIES

    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("capabilities") as t:
        c = t.cls
        caps = set(getattr(c, "capabilities", ()) or ())
        unknown = caps - set(CAPABILITIES)
        if unknown:
            _fail(f"unknown capabilities {sorted(unknown)}; known: {list(CAPABILITIES)}")
        if "model_file" in caps and not callable(getattr(c, "load_model", None)):
            _fail("declares 'model_file' but has no load_model(path)")


def check_learner_ask_tell(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """For ``n_rollouts`` rollouts on a :class:`LineSimulator` (past any initial design, into the planning),
    ``ask`` returns finite ``(n_batch >= 1, n_params)`` parameters within the bounds ``setup`` received, and
    ``tell`` takes the whole batch, neither raising."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("ask_tell") as t:
        t.run()


def check_learner_batch_size(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """Every batch ``ask`` returned in that run has ``batch_size`` rows (``bp learn --updates`` counts on it)."""
    from .experiment import batch_size_of

    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("batch_size") as t:
        asked, lr = t.run()
        declared = batch_size_of(lr)
        sizes = sorted({len(b) for b in asked})
        if sizes != [declared]:
            _fail(f"batch_size is {declared} but ask returned batches of {sizes} (bp learn --updates counts on it)")


def check_learner_reproducible(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """A learner set up with the same seed and told the same rollouts proposes the same batches as that run; one
    set up with another seed proposes other first batches (the seed ``setup`` receives is used)."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("reproducible") as t:
        first, _ = t.run()
        again, other = t.fresh(t.seed), t.fresh(t.seed + 1000)
        s = LineSimulator()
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


def check_learner_learned_state(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """Every public attribute the run added to the learner (beyond those of ``cls()``) ends in ``_``: learned
    state is kept apart from the hyperparameters."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("learned_state") as t:
        _, fitted = t.run()
        before = set(vars(t.cls()))
        new = set(vars(fitted)) - before
        bad = [n for n in new if not n.startswith("_") and not n.endswith("_")]
        if bad:
            _fail(f"learned state must live in attributes ending in '_' (set by setup): {sorted(bad)}")


def check_learner_tell_prefix(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """``tell`` accepts a prefix of the batch (a run cut by its budget or by Ctrl-C tells the rollouts that
    finished), three times over, and ``ask`` then still proposes finite parameters."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("tell_prefix") as t:
        t.run()
        t.told_prefixes()


def check_learner_warm_start(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """After ``warm_start`` with rollouts at four other cups, ``ask`` at a new cup proposes finite parameters (and
    a learner declaring the ``"warm_start"`` capability takes their rollouts in ``tell``)."""
    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("warm_start") as t:
        t.run()
        s = LineSimulator()
        lr = t.fresh()
        caps = set(getattr(t.cls, "capabilities", ()) or ())
        stored = [s.simulate(s.initial_parameters(np.random.default_rng(k)), s.cup_position(d))
                  for k, d in enumerate((2.2, 2.5, 3.3, 3.6))]
        lr.warm_start(stored)
        cup = s.cup_position(2.9)
        batch = np.asarray(lr.ask(cup))
        if batch.ndim != 2 or not np.all(np.isfinite(batch)):
            _fail("after warm_start() with rollouts at other cups, ask() must propose finite parameters")
        if "warm_start" in caps:
            lr.tell([s.simulate(p, cup) for p in batch])


def check_learner_learning_loop(learner_cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """In the learning loop (:func:`beerpong_core.learning.run_learning`, 23 rollouts under a cup that moves every
    3), each batch is thrown at the one cup it was asked for and every evaluated rollout is told, the cut last
    batch too."""
    from .learning import run_learning
    from .scenarios import ShiftingScenario

    with _Learner.of(learner_cls, n_rollouts=n_rollouts, seed=seed).checking("learning_loop") as t:
        t.run()
        t.told_prefixes()  # the loop's last batch is cut: a prefix again
        s = LineSimulator()
        lr = t.fresh()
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
        if sum(len(b) for b in told) != len(result.rollouts) or len(result.rollouts) != n:
            _fail(f"every evaluated rollout must be told: {len(result.rollouts)} evaluated, "
                  f"{sum(len(b) for b in told)} told")
        for (cup, _), batch in zip(asked, told, strict=False):
            if not all(np.array_equal(r.cup_position, cup) for r in batch):
                _fail("a batch must be thrown at the one cup it was asked for")


#: Every learner check, in the order the groups run them.
LEARNER_CHECKS: tuple[Callable[..., None], ...] = (
    check_learner_has_name, check_learner_hyperparameters, check_learner_get_params, check_learner_capabilities,
    check_learner_ask_tell, check_learner_batch_size, check_learner_reproducible, check_learner_learned_state,
    check_learner_tell_prefix, check_learner_warm_start, check_learner_learning_loop)


def learner_checks(cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0,
                   label: str | None = None) -> list[Check]:
    """The Learner contract as named checks, run on a :class:`LineSimulator`; ``cls`` is the class (or a :class:`Lazy`).

    The checks share the learner built with its defaults, the ``n_rollouts`` run and the prefix told, each made
    once.
    """
    shared = _Learner(cls, label=label, n_rollouts=n_rollouts, seed=seed)
    return [Check("learner", shared.plugin, _name_of(f, "learner"), partial(f, shared)) for f in LEARNER_CHECKS]


def check_learner(cls: Any, *, n_rollouts: int = LEARNER_ROLLOUTS, seed: int = 0) -> None:
    """Run every learner check on the class ``cls``."""
    for check in learner_checks(cls, n_rollouts=n_rollouts, seed=seed):
        check()


# ======================================================================= plugins
def check_entry_resolves(entry: Any) -> None:
    """The factory of a registry :class:`~beerpong_core.plugins.Entry` resolves: a ``Lazy`` names a module that
    imports and a name it has."""
    with _reporting(entry.kind[:-1], entry.name, "resolves"):
        try:
            resolve(entry.factory)
        except Exception as exc:  # noqa: BLE001
            _fail(f"its registered factory {entry.factory!r} does not import: {type(exc).__name__}: {exc}")


def registry_checks(registry: Any = None, *,
                    kinds: Sequence[str] = ("simulators", "learners", "scenarios")) -> list[Check]:
    """Every check on every registered plugin (what ``bp plugins --check`` runs).

    Each plugin's checks start with ``resolves`` (:func:`check_entry_resolves`); a registered factory that
    does not resolve (a :class:`~beerpong_core.plugins.Lazy` naming a missing module or class) has that one
    check only, failing.
    """
    from .plugins import get_registry

    reg = get_registry() if registry is None else registry
    groups: dict[str, Callable[..., list[Check]]] = {"simulators": simulator_checks, "learners": learner_checks,
                                                     "scenarios": scenario_checks}
    out: list[Check] = []
    for kind in kinds:
        for name, entry in sorted(reg.of(kind).items()):
            out.append(Check(kind[:-1], name, "resolves", partial(check_entry_resolves, entry)))
            try:
                resolve(entry.factory)
            except Exception:  # noqa: BLE001 - reported by the resolves check
                continue
            out += groups[kind](entry.factory, label=name)
    return out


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


# ============================================================= registering plugins under test
@contextmanager
def registered(*, simulators: dict[str, Any] | None = None, learners: dict[str, Any] | None = None,
               scenarios: dict[str, Any] | None = None) -> Iterator[Any]:
    """Within the block, these factories are registered by name beside the installed plugins.

    For tests that run a plugin under development (or the kit's :class:`LineSimulator`) through beerpong's
    own assembly, which takes registered names only (a :class:`~beerpong_core.spec.RunSpec`,
    ``Experiment``, ``bp learn`` in process)::

        with registered(simulators={"line": LineSimulator}, learners={"mine": MyLearner}):
            result = run(RunSpec(learner="mine", simulator="line", cup=2.8, rollouts=40))

    Yields the registry; the process's plugins are loaded anew before and after.
    """
    from . import plugins
    from .hookspecs import hookimpl

    class _UnderTest:
        @hookimpl
        def bp_register_simulators(self, register: Callable[..., None]) -> None:
            for name, factory in (simulators or {}).items():
                register(name, factory, description="registered by beerpong_core.testing.registered")

        @hookimpl
        def bp_register_learners(self, register: Callable[..., None]) -> None:
            for name, factory in (learners or {}).items():
                register(name, factory, description="registered by beerpong_core.testing.registered")

        @hookimpl
        def bp_register_scenarios(self, register: Callable[..., None]) -> None:
            for name, factory in (scenarios or {}).items():
                register(name, factory, description="registered by beerpong_core.testing.registered")

    plugins.reset()
    try:
        yield plugins.get_registry(extra_plugins=[_UnderTest()])
    finally:
        plugins.reset()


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
