"""One experiment assembly: simulator x learner x scenario x store, used by ``bp learn``, the benchmarks and Python.

::

    from beerpong_core.experiment import Experiment

    exp = Experiment(learner="osp", cup=3.0, seed=1)
    result = exp.run(n_rollouts=40, out="bp-runs/osp.h5")
    print(result.first_success, result.best_reward, result.best_params)

:class:`Experiment` holds the configuration (names of registered plugins, or
ready objects, and their settings); :meth:`Experiment.build` assembles it
once, and :meth:`Experiment.run` runs the learning loop
(:func:`beerpong_core.learning.run_learning`), every rollout stored as it
finishes when ``out`` is given.  What is decided here, once for every caller:

* **Settings.**  ``learner_settings`` are checked against the learner's
  declared ``hyperparameters`` and ``scenario_settings`` against the
  scenario's ``options`` (unknown names are refused, with the closest known
  one); every scenario factory also gets ``cup``, ``cup_range`` and ``seed``.
* **Seeding.**  ``seed`` draws the simulator's initial parameters, seeds the
  learner and the scenario.
* **The task.**  The learner's ``setup`` gets the simulator's
  :class:`~beerpong_core.task.Task` (``task=``) when it accepts one.
* **Warm start.**  Stored rollouts are loaded only from runs of the same
  simulator configuration (its config hash) and policy length; other
  configurations are refused unless ``allow_mixed_sim``.  A learner that does
  not declare the ``"warm_start"`` capability is refused warm-start data (it
  would ignore it).
* **Model files.**  ``model`` needs the ``"model_file"`` capability (``load_model``).
* **Execution.**  ``workers`` > 1 evaluates batches in worker processes
  (:mod:`beerpong_core.executors`); results are identical to a serial run.
"""

from __future__ import annotations

import inspect
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .errors import ConfigError
from .learning import LearnResult, parse_settings, run_learning, type_name
from .rollout import Rollout
from .task import Task, task_of

__all__ = ["Experiment", "ExperimentResult", "load_warm_start", "setup_learner", "capabilities_of",
           "batch_size_of", "scenario_options_of"]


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


def fit_cache_file(store: str | os.PathLike) -> Path:
    """Where the fitted models of a warm-start store are shipped: ``NAME.gp-fits.json`` beside ``NAME.h5``."""
    p = Path(store)
    return p.with_name(p.stem + ".gp-fits.json")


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


def load_warm_start(paths: Sequence[str], sim_hash: str, allow_mixed: bool, n_params: int | None = None) -> list[Rollout]:
    """Rollouts of every run in ``paths``; refuses other simulator configurations unless ``allow_mixed``.

    Runs whose policies have another number of parameters than ``n_params`` are refused whatever
    ``allow_mixed`` says: no learner can use them.
    """
    from .store import open_store

    rollouts: list[Rollout] = []
    for path in paths:
        with open_store(path) as store:
            runs = store.runs()
            if not runs:
                raise ConfigError(f"warm-start file {path!r} holds no runs", "record rollouts first (bp learn --out FILE)")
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
                rollouts.extend(store.rollouts(run=run.run_id))
    return rollouts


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


@dataclass
class Experiment:
    """A learning experiment's configuration (see the module docstring).

    ``learner``, ``simulator`` and ``scenario`` are registered names (``bp
    plugins`` lists them) or ready objects: a learner instance not yet set
    up, a simulator object, a scenario object.  Settings apply to names only.
    """

    learner: Any = "osp"
    simulator: Any = "drake"
    scenario: Any = "static"
    cup: float | None = None  # m; default: the simulator's default cup
    seed: int = 0
    learner_settings: Mapping[str, Any] = field(default_factory=dict)
    scenario_settings: Mapping[str, Any] = field(default_factory=dict)
    simulator_options: Mapping[str, Any] = field(default_factory=dict)
    warm_start: Sequence[str] = ()
    allow_mixed_sim: bool = False
    model: str | None = None  # a model file for a learner with the "model_file" capability
    workers: int = 1
    record_trajectory: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"the seed must be a non-negative integer, got {self.seed!r}", "use --seed 0, 1, 2, ...")
        if isinstance(self.workers, bool) or not isinstance(self.workers, (int, np.integer)) or self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers!r}", "use --workers 1 (serial) or more")
        if isinstance(self.warm_start, (str, os.PathLike)):
            self.warm_start = (self.warm_start,)
        self.warm_start = tuple(str(p) for p in self.warm_start)
        self._built = False

    # ------------------------------------------------------------------ names
    @property
    def learner_name(self) -> str:
        return self.learner if isinstance(self.learner, str) else str(getattr(self.learner, "name", type(self.learner).__name__))

    @property
    def simulator_name(self) -> str:
        return self.simulator if isinstance(self.simulator, str) else str(getattr(self.simulator, "name", "custom"))

    @property
    def scenario_name(self) -> str:
        return self.scenario if isinstance(self.scenario, str) else str(getattr(self.scenario, "name", "custom"))

    @staticmethod
    def learner_class(name: str) -> type:
        """The class registered as learner ``name`` (imports it)."""
        from .plugins import get_registry, resolve

        return resolve(get_registry().get("learners", name).factory)

    # ------------------------------------------------------------------ build
    def build(self) -> "Experiment":
        """Assemble simulator, learner (set up), scenario, warm start and model; idempotent.  Returns self.

        Sets ``simulator_``, ``learner_``, ``scenario_``, ``task_``,
        ``cup_distance_``, ``prior_`` (the warm-start rollouts) and
        ``simulator_hash_``.
        """
        if self._built:
            return self
        from .plugins import call_factory, get_registry
        from .store import config_hash

        reg = get_registry()
        # the learner first: its settings are the likeliest user mistake, and it is the cheapest to build
        if isinstance(self.learner, str):
            cls = self.learner_class(self.learner)
            hyper = _check_settings(self.learner_settings, dict(getattr(cls, "hyperparameters", {}) or {}),
                                    f"learner {self.learner!r}", "hyperparameter", "--set")
            learner = call_factory(reg.get("learners", self.learner), hyper, given_as="--set")
        else:
            if self.learner_settings:
                raise ConfigError("learner_settings apply to a learner given by name", "construct the learner with them")
            learner = self.learner
        if self.warm_start and "warm_start" not in capabilities_of(learner):
            raise ConfigError(f"learner {self.learner_name!r} does not use stored rollouts (it does not declare the "
                              "'warm_start' capability), so --warm-start would do nothing",
                              "drop --warm-start, or use a learner that warm-starts (bp plugins --details lists them)")
        if self.model is not None and ("model_file" not in capabilities_of(learner)
                                       or not callable(getattr(learner, "load_model", None))):
            raise ConfigError(f"learner {self.learner_name!r} takes no model file (it does not declare the "
                              "'model_file' capability)", "drop --model, or use a learner that loads one (osp)")
        if isinstance(self.simulator, str):
            entry = reg.get("simulators", self.simulator)
            sim = call_factory(entry, self.simulator_options, given_as="simulator option")
        else:
            if self.simulator_options:
                raise ConfigError("simulator_options apply to a simulator given by name", "construct it with them")
            sim = self.simulator
        if self.workers > 1 and not isinstance(self.simulator, str):
            raise ConfigError("workers > 1 needs the simulator by its registered name (each worker builds its own)",
                              "pass simulator='drake' (and simulator_options), or workers=1")
        cup = sim.default_cup if self.cup is None else float(self.cup)
        sim.cup_position(cup)  # validates the range
        if isinstance(self.scenario, str):
            factory = reg.get("scenarios", self.scenario).factory
            options = _check_settings(self.scenario_settings, scenario_options_of(factory),
                                      f"scenario {self.scenario!r}", "option", "--scenario-set")
            scenario = call_factory(reg.get("scenarios", self.scenario), options, given_as="--scenario-set", cup=cup,
                                    cup_range=tuple(sim.cup_range), seed=int(self.seed))
        else:
            if self.scenario_settings:
                raise ConfigError("scenario_settings apply to a scenario given by name", "construct it with them")
            scenario = self.scenario
        task = setup_learner(learner, sim, int(self.seed))
        sim_hash = config_hash(sim.config())
        prior: list[Rollout] = []
        if self.warm_start:
            prior = load_warm_start(self.warm_start, sim_hash, self.allow_mixed_sim, sim.n_params)
            cache = getattr(learner, "fit_cache_", None)
            if cache is not None:  # fitted models shipped beside the data (docs/learners.md, "Warm start")
                for path in self.warm_start:
                    cache.add_source(fit_cache_file(path))
            learner.warm_start(prior)
        if self.model is not None:
            learner.load_model(self.model)
        self.simulator_, self.learner_, self.scenario_, self.task_ = sim, learner, scenario, task
        self.cup_distance_, self.prior_, self.simulator_hash_ = cup, prior, sim_hash
        self._built = True
        return self

    def total_rollouts(self, n_rollouts: int | None = None, n_updates: int | None = None) -> int:
        """How many rollouts a run of this length throws (for progress bars)."""
        self.build()
        if n_rollouts is not None:
            return int(n_rollouts)
        return int(n_updates or 0) * batch_size_of(self.learner_)

    def metadata(self) -> dict[str, Any]:
        """What the store records with the run (besides the rollouts)."""
        self.build()
        return dict(learner=self.learner_name, learner_params=self.learner_.get_params(),
                    scenario=self.scenario_name, scenario_config=dict(self.scenario_.config()),
                    simulator=self.simulator_name, simulator_config=dict(self.simulator_.config()),
                    seed=int(self.seed), n_params=int(self.simulator_.n_params),
                    extra={"warm_start": list(self.warm_start), "model": self.model,
                           "workers": int(self.workers), "cup": self.cup_distance_,
                           "parameter_names": list(self.task_.parameter_names or ())})

    # -------------------------------------------------------------------- run
    def run(self, n_rollouts: int | None = None, n_updates: int | None = None, *, out: str | os.PathLike | None = None,
            on_rollout: Callable[[int, Rollout], None] | None = None,
            until: Callable[[LearnResult], bool] | None = None,
            on_open: Callable[[Any], None] | None = None) -> ExperimentResult:
        """Run the learning loop for ``n_rollouts`` rollouts or ``n_updates`` updates (default 100 rollouts).

        With ``out``, every rollout is appended to a new run in that HDF5 store
        the moment its batch returns (``on_open(writer)`` is called once the
        run exists).  ``on_rollout(k, rollout)`` sees every rollout,
        ``until(result)`` can end the run early.  Run once per Experiment: the
        learner carries its state.
        """
        if n_rollouts is None and n_updates is None:
            n_rollouts = 100
        if n_rollouts is not None and n_updates is not None:
            raise ConfigError("both a number of rollouts and of updates given", "use one of them")
        for name, value in (("rollouts", n_rollouts), ("updates", n_updates)):
            if value is not None and (isinstance(value, bool) or int(value) != value or value < 1):
                raise ConfigError(f"the number of {name} must be an integer >= 1, got {value!r}",
                                  f"use --{name} N with N >= 1")
        self.build()
        if getattr(self, "_ran", False):
            raise ConfigError("this Experiment has run already (its learner carries the learned state)",
                              "make a new Experiment for another run")
        self._ran = True
        from .executors import SimulatorSpec, make_executor

        spec = SimulatorSpec(self.simulator_name, dict(self.simulator_options)) if self.workers > 1 else None
        executor = make_executor(spec, self.simulator_, int(self.workers))
        result = ExperimentResult(learner=self.learner_)
        try:
            if out is None:
                learned = run_learning(self.simulator_, self.learner_, self.scenario_, n_rollouts=n_rollouts,
                                       n_updates=n_updates, executor=executor, on_rollout=on_rollout,
                                       record_trajectory=self.record_trajectory, until=until)
            else:
                from .store import RolloutStore

                out_path = Path(out)
                make_out_directory(out_path)
                with RolloutStore.create_run(out_path, **self.metadata()) as writer:
                    result.out, result.run_id = str(out_path), writer.run_id
                    if on_open is not None:
                        on_open(writer)
                    learned = run_learning(self.simulator_, self.learner_, self.scenario_, n_rollouts=n_rollouts,
                                           n_updates=n_updates, writer=writer, executor=executor,
                                           on_rollout=on_rollout, record_trajectory=self.record_trajectory,
                                           until=until)
        finally:
            executor.close()
        for name in ("rollouts", "n_updates", "seconds", "interrupted", "stop_signal"):
            setattr(result, name, getattr(learned, name))
        return result


def _check_settings(settings: Mapping[str, Any], declared: Mapping[str, Any], owner: str, what: str,
                    option: str) -> dict[str, Any]:
    """Settings given as Python values or as ``key=value`` strings, checked against ``declared`` (name -> type)."""
    if isinstance(settings, (list, tuple)):
        return parse_settings(settings, declared, owner, option=option, what=what)
    out = {}
    for key, value in dict(settings).items():
        if key not in declared:
            # the same message as the command line's
            parse_settings([f"{key}=0"], declared, owner, option=option, what=what)
        kind = declared[key]
        if isinstance(value, str) and kind is not str:
            value = parse_settings([f"{key}={value}"], {key: kind}, owner, option=option, what=what)[key]
        elif not _fits(value, kind):
            raise ConfigError(f"{owner}: {what} {key}={value!r} is not of type {type_name(kind)}",
                              f"give {key} a {type_name(kind)}")
        out[key] = value
    return out


def _fits(value: Any, kind: Any) -> bool:
    import typing

    args = typing.get_args(kind)
    if args:
        return any(_fits(value, a) for a in args)
    if kind is type(None):
        return value is None
    if kind is float:
        return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if isinstance(kind, type):
        return isinstance(value, kind)
    return True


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
