"""A run assembled from its :class:`~beerpong_core.spec.RunSpec`: simulator x learner x scenario x store.

::

    from beerpong_core.experiment import Experiment, run
    from beerpong_core.spec import RunSpec

    result = run(RunSpec(learner="osp", cup=3.0, seed=1, rollouts=40), out="bp-runs/osp.h5")
    print(result.first_success, result.best_reward, result.best_params)

    exp = Experiment(RunSpec(learner="power", cup=2.8)).build()   # or drive ask/tell yourself
    exp.simulator_, exp.learner_, exp.scenario_

:func:`run` runs a spec: every entry point (``bp learn``, ``bp rerun``,
``bp bench``'s trials, the README's Python API) goes through it, and through
:class:`Experiment`, which builds the parts once.  What is decided here, once
for every caller:

* **Plugins.**  Simulators, learners and scenarios are built from the
  registry here only (:func:`build_simulator`, :func:`build_scenario`),
  through :func:`beerpong_core.plugins.call_factory`.
* **Settings.**  ``learner_settings`` are checked against the learner's
  declared ``hyperparameters``, ``scenario_settings`` against the scenario's
  ``options`` and ``simulator_settings`` against the simulator's ``options``
  when its factory declares them (unknown names are refused, with the
  closest known one); settings given as text are typed.  The spec a run
  stores (:attr:`Experiment.spec_`) holds the typed values.
* **Seeding.**  ``seed`` draws the simulator's initial parameters, seeds the
  learner and the scenario.
* **The task.**  The learner's ``setup`` gets the simulator's
  :class:`~beerpong_core.task.Task` (``task=``) when it accepts one.
* **Warm start.**  Stored rollouts are loaded only from runs of the same
  simulator configuration (its config hash) and policy length; other
  configurations are refused unless ``allow_mixed_sim``.  A learner that does
  not declare the ``"warm_start"`` capability is refused warm-start data (it
  would ignore it).  The learner is told the stores' paths (``sources=``)
  when its ``warm_start`` takes them.
* **Model files.**  ``model`` needs the ``"model_file"`` capability (``load_model``).
* **Execution.**  ``workers`` > 1 evaluates batches in worker processes
  (:mod:`beerpong_core.executors`); results are identical to a serial run.
"""

from __future__ import annotations

import inspect
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError
from .learning import LearnResult, run_learning
from .rollout import Rollout
from .settings import check_settings
from .spec import RunSpec, settings_from_pairs
from .task import Task, task_of

__all__ = ["Experiment", "ExperimentResult", "run", "build_simulator", "build_scenario", "typed_settings",
           "load_warm_start", "setup_learner", "capabilities_of", "batch_size_of", "scenario_options_of",
           "simulator_options_of", "option_defaults"]


def capabilities_of(learner: Any) -> frozenset[str]:
    """The capabilities a learner (class or instance) declares (``beerpong_core.learner.CAPABILITIES``)."""
    return frozenset(getattr(learner, "capabilities", ()) or ())


def batch_size_of(learner: Any) -> int:
    """How many rollouts one ``ask`` of this learner instance returns (1 if it does not say)."""
    return max(1, int(getattr(learner, "batch_size", 1) or 1))


def scenario_options_of(factory: Any) -> dict[str, Any]:
    """``name -> type`` of the options a scenario factory declares (``options``; none if it declares none)."""
    from .plugins import resolve

    return dict(getattr(resolve(factory), "options", {}) or {})


def simulator_options_of(factory: Any) -> dict[str, Any] | None:
    """``name -> type`` of the settings a simulator factory declares (``options``), or None when it declares none
    (its settings then reach the factory unchecked)."""
    from .plugins import resolve

    options = getattr(resolve(factory), "options", None)
    return None if options is None else dict(options)


def option_defaults(factory: Any, options: Mapping[str, Any]) -> dict[str, Any]:
    """The defaults of a scenario's or simulator's ``options``: the factory's keyword defaults, or what its
    ``defaults`` mapping says (only the options given are passed to the factory)."""
    from .plugins import resolve

    obj = resolve(factory)
    params: Mapping[str, inspect.Parameter]
    try:
        params = inspect.signature(obj).parameters
    except (TypeError, ValueError):
        params = {}
    out = {k: params[k].default for k in options if k in params and params[k].default is not inspect.Parameter.empty}
    out.update({k: v for k, v in dict(getattr(obj, "defaults", {}) or {}).items() if k in options})
    return out


#: Per kind of plugin: (what its settings are called, the command-line option that gives them).
_SETTING_WORDS = {"learners": ("hyperparameter", "--set"), "simulators": ("setting", "--sim-set"),
                  "scenarios": ("option", "--scenario-set")}


def typed_settings(kind: str, name: str, settings: Mapping[str, Any] | Sequence[str]) -> dict[str, Any]:
    """``settings`` of the registered ``kind`` (``"learners"``, ``"simulators"``, ``"scenarios"``) ``name``,
    checked against what it declares and typed (text such as ``"1.5"`` or ``["kappa=1.5"]`` becomes 1.5).

    A learner declares ``hyperparameters``, a scenario ``options``; a simulator whose factory declares no
    ``options`` gets its settings unchecked.  Every setting of a run is read here.
    """
    from .plugins import get_registry, resolve

    factory = get_registry().get(kind, name).factory
    if kind == "learners":
        declared: dict[str, Any] | None = dict(getattr(resolve(factory), "hyperparameters", {}) or {})
    elif kind == "simulators":
        declared = simulator_options_of(factory)
    else:
        declared = scenario_options_of(factory)
    if declared is None:
        return dict(settings) if isinstance(settings, Mapping) else settings_from_pairs(settings, "simulator_settings")
    what, option = _SETTING_WORDS[kind]
    return check_settings(settings, declared, f"{kind[:-1]} {name!r}", what=what, option=option)


_SIMULATORS: dict[str, Any] = {}  # this process's simulators, by name and settings (build_simulator(cached=True))


def build_simulator(name: str, settings: Mapping[str, Any] | Sequence[str] | None = None, *,
                    cached: bool = False) -> Any:
    """The registered simulator ``name`` with ``settings`` (:func:`typed_settings`).

    ``cached``: this process's simulator of the same name and settings, built once (a worker's: a Drake
    simulator costs about a second to build and cannot be pickled).  Every simulator beerpong builds from the
    registry is built here.
    """
    from .plugins import call_factory, get_registry

    settings = typed_settings("simulators", name, settings or {})
    entry = get_registry().get("simulators", name)
    if not cached:
        return call_factory(entry, settings, given_as="--sim-set")
    key = json.dumps([name, settings], sort_keys=True, default=repr)
    if key not in _SIMULATORS:
        _SIMULATORS[key] = call_factory(entry, settings, given_as="--sim-set")
    return _SIMULATORS[key]


def build_scenario(name: str, settings: Mapping[str, Any], cup: float, cup_range: tuple[float, float],
                   seed: int) -> Any:
    """The registered scenario ``name`` with ``settings`` (:func:`typed_settings`), starting from ``cup``
    within ``cup_range``, seeded."""
    from .plugins import call_factory, get_registry

    options = typed_settings("scenarios", name, settings)
    return call_factory(get_registry().get("scenarios", name), options, given_as="--scenario-set", cup=cup,
                        cup_range=tuple(cup_range), seed=int(seed))


def setup_learner(learner: Any, simulator: Any, seed: int, initial: np.ndarray | None = None,
                  task: Task | None = None) -> Task:
    """``learner.setup`` as every caller does it: bounds and task of ``simulator``, the seeded initial policy.

    ``initial`` (n_params,) defaults to ``simulator.initial_parameters(default_rng(seed))``.
    Returns the task.
    """
    task = task_of(simulator) if task is None else task
    if initial is None:
        initial = simulator.initial_parameters(np.random.default_rng(seed))
    bounds = tuple(np.asarray(b, dtype=float) for b in simulator.parameter_bounds())
    try:
        accepts_task = "task" in inspect.signature(learner.setup).parameters
    except (TypeError, ValueError):
        accepts_task = False
    if accepts_task:
        learner.setup(simulator.n_params, bounds, initial, seed, task=task)
    else:  # a learner written against the protocol before the task existed
        learner.setup(simulator.n_params, bounds, initial, seed)
    return task


def load_warm_start(paths: Sequence[str], sim_hash: str, allow_mixed: bool,
                    n_params: int | None = None) -> Sequence[Rollout]:
    """Rollouts of every run in ``paths``; refuses other simulator configurations unless ``allow_mixed``.

    Runs whose policies have another number of parameters than ``n_params`` are refused whatever
    ``allow_mixed`` says: no learner can use them.  The rollouts come as a
    :class:`~beerpong_core.store.stored_rollouts.StoredRollouts`: their columns read and checked, each built
    only when a learner asks for it (a learner that chooses on the columns builds only what it keeps).
    """
    from .store import open_store
    from .store.stored_rollouts import StoredRollouts

    parts: list[StoredRollouts] = []
    for path in paths:
        with open_store(path) as store:
            runs = store.runs()
            if not runs:
                raise ConfigError(f"warm-start file {path!r} holds no runs",
                                  "record rollouts first (bp learn --out FILE)")
            for run in runs:
                stored = run.metadata.get("n_params")
                if n_params is not None and stored is not None and int(stored) != n_params:
                    raise ConfigError(
                        f"warm-start file {path!r}, {run.run_id}, holds rollouts of {int(stored)} parameters; "
                        f"this simulator's policy has {n_params}",
                        "warm-start from rollouts of the same policy (--allow-mixed-sim does not change this)")
                other = run.metadata.get("simulator_config_hash")
                if other != sim_hash and not allow_mixed:
                    raise ConfigError(
                        f"warm-start file {path!r}, {run.run_id}, was recorded with a different simulator "
                        f"configuration (hash {other}, this run uses {sim_hash})",
                        "warm-start from data of the same simulator configuration, or pass --allow-mixed-sim "
                        "if you know the difference does not matter")
            parts.append(store.stored_rollouts(run=[r.run_id for r in runs]))
    return StoredRollouts.concat(parts)


@dataclass
class ExperimentResult(LearnResult):
    """What :meth:`Experiment.run` returns: the :class:`~beerpong_core.learning.LearnResult` and where it went."""

    out: str | None = None  # the store written, if any
    run_id: str | None = None
    learner: Any = None  # the learner object, after the run

    @property
    def best(self) -> Rollout | None:
        """The rollout with the highest reward (the first of equals), or None."""
        return max(self.rollouts, key=lambda r: r.reward) if self.rollouts else None

    @property
    def best_reward(self) -> float | None:
        return None if self.best is None else float(self.best.reward)

    @property
    def best_params(self) -> np.ndarray | None:
        """(n_params,): the parameters of :attr:`best`."""
        return None if self.best is None else self.best.parameters.copy()


class Experiment:
    """A run's parts, built from its :class:`~beerpong_core.spec.RunSpec` (see the module docstring).

    ``Experiment(spec)``, or ``Experiment(**fields)`` for ``Experiment(RunSpec(**fields))``;
    ``reuse_simulator``: this process's simulator of the same name and settings, built once
    (:func:`build_simulator`), as a bench's worker runs trial after trial.
    :meth:`build` sets ``simulator_``, ``learner_`` (set up, warm-started),
    ``scenario_``, ``task_``, ``cup_distance_``, ``prior_`` (the warm-start
    rollouts), ``simulator_hash_`` and ``spec_`` (the spec with its settings
    typed: what the store records); :meth:`run` runs it once.
    """

    def __init__(self, spec: RunSpec | None = None, /, *, reuse_simulator: bool = False, **fields: Any) -> None:
        if spec is not None and fields:
            raise ConfigError("Experiment takes a RunSpec or its fields, not both", "use Experiment(spec.replace(...))")
        if spec is not None and not isinstance(spec, RunSpec):
            raise ConfigError(f"Experiment takes a RunSpec, got {type(spec).__name__}", "use Experiment(RunSpec(...))")
        self.spec = spec if spec is not None else RunSpec(**fields)
        self.reuse_simulator = reuse_simulator  # this process's simulator of the same settings (a bench worker's)
        self._built = False
        self._ran = False

    def __repr__(self) -> str:
        return f"Experiment({self.spec!r})"

    @staticmethod
    def learner_class(name: str) -> type:
        """The class registered as learner ``name`` (imports it)."""
        from .plugins import get_registry, resolve

        return resolve(get_registry().get("learners", name).factory)

    # ------------------------------------------------------------------ build
    def build(self) -> Experiment:
        """Assemble simulator, learner (set up), scenario, warm start and model; idempotent.  Returns self."""
        if self._built:
            return self
        from .plugins import call_factory, get_registry
        from .store import config_hash

        spec = self.spec
        # the learner first: its settings are the likeliest user mistake, and it is the cheapest to build
        hyper = typed_settings("learners", spec.learner, spec.learner_settings)
        learner = call_factory(get_registry().get("learners", spec.learner), hyper, given_as="--set")
        if spec.warm_start and "warm_start" not in capabilities_of(learner):
            raise ConfigError(f"learner {spec.learner!r} does not use stored rollouts (it does not declare the "
                              "'warm_start' capability), so --warm-start would do nothing",
                              "drop --warm-start, or use a learner that warm-starts (bp plugins --details lists them)")
        if spec.model is not None and ("model_file" not in capabilities_of(learner)
                                       or not callable(getattr(learner, "load_model", None))):
            raise ConfigError(f"learner {spec.learner!r} takes no model file (it does not declare the "
                              "'model_file' capability)", "drop --model, or use a learner that loads one (osp)")
        sim_settings = typed_settings("simulators", spec.simulator, spec.simulator_settings)
        sim = build_simulator(spec.simulator, sim_settings, cached=self.reuse_simulator)
        cup = sim.default_cup if spec.cup is None else float(spec.cup)
        sim.cup_position(cup)  # validates the range
        scenario_options = typed_settings("scenarios", spec.scenario, spec.scenario_settings)
        scenario = build_scenario(spec.scenario, scenario_options, cup, tuple(sim.cup_range), spec.seed)
        task = setup_learner(learner, sim, spec.seed)
        sim_hash = config_hash(sim.config())
        prior: Sequence[Rollout] = []
        if spec.warm_start:
            prior = load_warm_start(spec.warm_start, sim_hash, spec.allow_mixed_sim, sim.n_params)
            _tell_warm_start(learner, prior, spec.warm_start)
        if spec.model is not None:
            learner.load_model(spec.model)
        self.simulator_, self.learner_, self.scenario_, self.task_ = sim, learner, scenario, task
        self.cup_distance_, self.prior_, self.simulator_hash_ = cup, prior, sim_hash
        self.spec_ = spec.replace(learner_settings=hyper, simulator_settings=sim_settings,
                                  scenario_settings=scenario_options, **dict([spec.budget]))
        self._built = True
        return self

    def total_rollouts(self) -> int:
        """How many rollouts the run throws (for progress bars)."""
        self.build()
        what, n = self.spec.budget
        return n if what == "rollouts" else n * batch_size_of(self.learner_)

    def metadata(self) -> dict[str, Any]:
        """What the store records with the run (besides the rollouts), the resolved spec included."""
        self.build()
        return dict(learner=self.spec.learner, learner_params=self.learner_.get_params(),
                    scenario=self.spec.scenario, scenario_config=dict(self.scenario_.config()),
                    simulator=self.spec.simulator, simulator_config=dict(self.simulator_.config()),
                    seed=self.spec.seed, n_params=int(self.simulator_.n_params), spec=self.spec_.to_dict(),
                    extra={"warm_start": list(self.spec.warm_start), "model": self.spec.model,
                           "workers": self.spec.workers, "cup": self.cup_distance_,
                           "parameter_names": list(self.task_.parameter_names or ())})

    # -------------------------------------------------------------------- run
    def run(self, *, out: str | os.PathLike | None = None, writer: Any = None,
            on_rollout: Callable[[int, Rollout], None] | None = None,
            until: Callable[[LearnResult], bool] | None = None,
            on_open: Callable[[Any], None] | None = None) -> ExperimentResult:
        """Run the learning loop for the spec's budget, once.

        With ``out``, every rollout is appended to a new run in that HDF5 store
        the moment its batch returns (``on_open(writer)`` is called once the
        run exists); ``writer`` is any object with the store writer's
        ``append_many`` instead (a bench's worker keeps the rows this way).
        ``on_rollout(k, rollout)`` sees every rollout, ``until(result)`` can
        end the run early.
        """
        if out is not None and writer is not None:
            raise ConfigError("both out and writer given", "give one of them")
        self.build()
        if self._ran:
            raise ConfigError("this Experiment has run already (its learner carries the learned state)",
                              "make a new Experiment for another run")
        self._ran = True
        from .executors import SimulatorSpec, make_executor

        spec = self.spec_
        workers_spec = SimulatorSpec(spec.simulator, dict(spec.simulator_settings)) if spec.workers > 1 else None
        executor = make_executor(workers_spec, self.simulator_, spec.workers)
        result = ExperimentResult(learner=self.learner_)
        budget: dict[str, Any] = {"n_rollouts": spec.rollouts, "n_updates": spec.updates}
        loop: dict[str, Any] = dict(executor=executor, on_rollout=on_rollout,
                                    record_trajectory=spec.record_trajectory, until=until)
        try:
            if out is None:
                learned = run_learning(self.simulator_, self.learner_, self.scenario_, writer=writer, **budget, **loop)
            else:
                from .store import RolloutStore

                out_path = Path(out)
                make_out_directory(out_path)
                with RolloutStore.create_run(out_path, **self.metadata()) as store_writer:
                    result.out, result.run_id = str(out_path), store_writer.run_id
                    if on_open is not None:
                        on_open(store_writer)
                    learned = run_learning(self.simulator_, self.learner_, self.scenario_, writer=store_writer,
                                           **budget, **loop)
        finally:
            executor.close()
        for name in ("rollouts", "n_updates", "seconds", "interrupted", "stop_signal"):
            setattr(result, name, getattr(learned, name))
        return result


def run(spec: RunSpec, **options: Any) -> ExperimentResult:
    """Run ``spec``: ``Experiment(spec).run(**options)`` (``out=``, ``on_rollout=``, ``until=``, ...)."""
    return Experiment(spec).run(**options)


def _tell_warm_start(learner: Any, rollouts: Sequence[Rollout], sources: Sequence[str]) -> None:
    """``learner.warm_start(rollouts)``, with ``sources=`` (the stores' paths) when its ``warm_start`` takes it."""
    try:
        takes_sources = "sources" in inspect.signature(learner.warm_start).parameters
    except (TypeError, ValueError):
        takes_sources = False
    if takes_sources:
        learner.warm_start(rollouts, sources=tuple(sources))
    else:
        learner.warm_start(rollouts)


def make_out_directory(out_path: Path) -> None:
    """Create an output file's directory, or say in one line why it cannot be (never a traceback)."""
    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        blocking = next((p for p in [*reversed(out_path.parent.parents), out_path.parent] if p.is_file()), None)
        if blocking is not None:
            raise ConfigError(f"--out {str(out_path)!r} lies under {str(blocking)!r}, which is a file",
                              "give --out a path in a directory") from None
        raise ConfigError(f"cannot create the directory {str(out_path.parent)!r} for --out: {exc.strerror or exc}",
                          "give --out a path in a directory you can write to") from None
