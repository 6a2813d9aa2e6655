"""The run spec: one learning run as a value, what every entry point runs and every store records.

::

    from beerpong_core.spec import RunSpec
    from beerpong_core.experiment import run

    spec = RunSpec(learner="osp", cup=3.0, seed=1, rollouts=30, learner_settings={"kappa": 1.0})
    result = run(spec, out="bp-runs/api.h5")

A :class:`RunSpec` names the simulator, the learner and the scenario by their
registered names (``bp plugins``) with their settings, and gives the seed,
the budget (``rollouts`` or ``updates``), the warm-start stores, a model file
and the number of workers.  It is frozen and JSON-serialisable
(:meth:`RunSpec.to_dict`, :meth:`RunSpec.from_dict`); ``bp learn`` parses its
flags into one, a bench is a list of them, the gymnasium environment builds
its simulator and scenario from one, and every stored run carries the one it
ran (``bp store info``; ``bp rerun`` runs it again).

What is checked here, once for every caller: the types and ranges of the
fields themselves.  Whether the names are registered and the settings are
ones the plugins declare is checked when the run is assembled
(:class:`beerpong_core.experiment.Experiment`), which also turns settings
given as text (``"kappa=1.5"`` pairs from a command line) into typed values:
the spec a run stores is that resolved one.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import BeerpongError, ConfigError

__all__ = ["RunSpec", "DEFAULT_ROLLOUTS", "SPEC_VERSION", "settings_from_pairs"]

#: The budget of a spec that names neither ``rollouts`` nor ``updates``.
DEFAULT_ROLLOUTS = 100

#: Version of :meth:`RunSpec.to_dict`'s form (stored with every run).
SPEC_VERSION = 1

_SETTINGS = ("learner_settings", "simulator_settings", "scenario_settings")


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)  # numpy's integers too


@dataclass(frozen=True)
class RunSpec:
    """One learning run (see the module docstring).

    ``cup`` (m) is the cup the scenario starts from (the static scenario's
    only one); None: the simulator's default.  Exactly one of ``rollouts``
    and ``updates`` is the budget (neither: ``rollouts`` =
    :data:`DEFAULT_ROLLOUTS`).  ``warm_start`` holds the paths of stores whose
    rollouts the learner starts from (absolute, as :meth:`with_paths_resolved`
    makes them), ``allow_mixed_sim`` accepts ones recorded with another
    simulator configuration, ``model`` a model file (learners with the
    ``model_file`` capability).  ``workers`` > 1 throws a batch's rollouts in
    that many processes; the rollouts are the same.
    """

    learner: str = "osp"
    learner_settings: Mapping[str, Any] = field(default_factory=dict)
    simulator: str = "drake"
    simulator_settings: Mapping[str, Any] = field(default_factory=dict)
    scenario: str = "static"
    scenario_settings: Mapping[str, Any] = field(default_factory=dict)
    cup: float | None = None
    seed: int = 0
    rollouts: int | None = None
    updates: int | None = None
    warm_start: tuple[str, ...] = ()
    allow_mixed_sim: bool = False
    model: str | None = None
    workers: int = 1
    record_trajectory: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("learner", "simulator", "scenario"):
            value = getattr(self, name)
            if not (isinstance(value, str) and value.strip()):
                raise ConfigError(f"the {name} must be a registered name (bp plugins lists them), got {value!r}",
                                  f"give {name}= a name such as {_EXAMPLES[name]!r}")
        for name in _SETTINGS:
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):  # KEY=VALUE texts, as a command line gives them
                value = settings_from_pairs(value, name)
            if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
                raise ConfigError(f"{name} must map setting names to values, got {value!r}",
                                  f"give {name}={{'key': value}}")
            set_(self, name, dict(value))
        if self.cup is not None:
            if isinstance(self.cup, bool) or not isinstance(self.cup, (int, float)) or not math.isfinite(self.cup):
                raise ConfigError(f"the cup must be a distance in metres, got {self.cup!r}", "give cup=2.8, say")
            set_(self, "cup", float(self.cup))
        if not _is_int(self.seed) or self.seed < 0:
            raise ConfigError(f"the seed must be a non-negative integer, got {self.seed!r}", "use --seed 0, 1, 2, ...")
        set_(self, "seed", int(self.seed))
        if self.rollouts is not None and self.updates is not None:
            raise ConfigError("both a number of rollouts and of updates given", "use --rollouts N or --updates N")
        if self.rollouts is None and self.updates is None:
            set_(self, "rollouts", DEFAULT_ROLLOUTS)
        for name in ("rollouts", "updates"):
            value = getattr(self, name)
            if value is not None:
                if not _is_int(value) or value < 1:
                    raise ConfigError(f"the number of {name} must be an integer >= 1, got {value!r}",
                                      f"use --{name} N with N >= 1")
                set_(self, name, int(value))
        if not _is_int(self.workers) or self.workers < 1:
            raise ConfigError(f"workers must be an integer >= 1, got {self.workers!r}",
                              "use --workers 1 (serial) or more")
        set_(self, "workers", int(self.workers))
        paths = (self.warm_start,) if isinstance(self.warm_start, (str, os.PathLike)) else self.warm_start
        set_(self, "warm_start", tuple(os.fspath(p) for p in paths))
        if self.model is not None:
            set_(self, "model", os.fspath(self.model))
        for name in ("allow_mixed_sim", "record_trajectory"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}", f"give {name}=True")

    # ------------------------------------------------------------------ forms
    def replace(self, **changes: Any) -> RunSpec:
        """A copy with ``changes`` (checked as a new spec is); a new budget replaces the old one."""
        if "rollouts" in changes and "updates" not in changes:
            changes["updates"] = None
        elif "updates" in changes and "rollouts" not in changes:
            changes["rollouts"] = None
        return dataclasses.replace(self, **changes)

    def with_paths_resolved(self) -> RunSpec:
        """The spec with its warm-start and model paths made absolute (as stored: a rerun from another directory
        finds the same files)."""
        return self.replace(warm_start=tuple(os.path.abspath(p) for p in self.warm_start),
                            model=None if self.model is None else os.path.abspath(self.model))

    def command_line(self) -> str:
        """The ``bp learn`` command that runs this spec (without ``--out``)."""
        import shlex

        from .settings import setting_text as text

        words = ["bp", "learn", "--plugin", self.learner]
        words += [w for k, v in self.learner_settings.items() for w in ("--set", f"{k}={text(v)}")]
        if self.simulator != "drake" or self.simulator_settings:
            words += ["--sim", self.simulator]
        words += [w for k, v in self.simulator_settings.items() for w in ("--sim-set", f"{k}={text(v)}")]
        if self.scenario != "static":
            words += ["--scenario", self.scenario]
        words += [w for k, v in self.scenario_settings.items() for w in ("--scenario-set", f"{k}={text(v)}")]
        if self.cup is not None:
            words += ["--cup", f"{self.cup:g}"]
        what, n = self.budget
        words += ["--seed", str(self.seed), f"--{what}", str(n)]
        words += [w for p in self.warm_start for w in ("--warm-start", p)]
        words += ["--allow-mixed-sim"] if self.allow_mixed_sim else []
        words += ["--model", self.model] if self.model else []
        words += ["--workers", str(self.workers)] if self.workers != 1 else []
        words += ["--trajectories"] if self.record_trajectory else []
        return shlex.join(words)

    @property
    def budget(self) -> tuple[str, int]:
        """``("rollouts", n)`` or ``("updates", n)``."""
        return ("rollouts", self.rollouts) if self.rollouts is not None else ("updates", int(self.updates or 0))

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain JSON values (what a store records), with ``version``: :data:`SPEC_VERSION`."""
        d = dataclasses.asdict(self)
        d["warm_start"] = list(self.warm_start)
        return {"version": SPEC_VERSION, **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunSpec:
        """The spec :meth:`to_dict` gave (a :class:`ConfigError` naming what is wrong with any other dict)."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"a run spec is a JSON object, got {type(d).__name__}", "give the dict to_dict made")
        d = dict(d)
        version = d.pop("version", SPEC_VERSION)
        if version != SPEC_VERSION:
            raise ConfigError(f"run spec version {version!r}; this beerpong reads version {SPEC_VERSION}",
                              "upgrade beerpong to read it")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"a run spec has no field {', '.join(map(repr, unknown))}",
                              f"use the fields {', '.join(sorted(known))}")
        if "warm_start" in d and isinstance(d["warm_start"], list):
            d["warm_start"] = tuple(d["warm_start"])
        return cls(**d)


    @classmethod
    def of_run(cls, metadata: Mapping[str, Any], n_rollouts: int) -> tuple[RunSpec, bool]:
        """``(spec, stored)``: the spec a stored run carries (``stored`` True), or, for a run recorded before
        runs carried one, the spec its metadata describe (``stored`` False): its learner with every
        hyperparameter it recorded, its scenario with the options its configuration shows, its seed, cup,
        warm-start files and workers, and its ``n_rollouts`` stored rollouts as the budget."""
        stored = metadata.get("spec")
        if isinstance(stored, Mapping):
            return cls.from_dict(stored), True
        extra = dict(metadata.get("extra") or {})
        scenario = str(metadata.get("scenario") or "static")
        config = dict(metadata.get("scenario_config") or {})
        cup = extra.get("cup", config.get("cup"))
        settings: dict[str, Any] = {}
        if scenario == "shifting":
            settings = {k: config[k] for k in ("every", "low", "high") if config.get(k) is not None}
            if config.get("first_cup") is None:
                settings["draw_first"] = True
            else:
                cup = config["first_cup"]
        elif scenario != "static":  # another scenario: its configuration's keys that are also its options
            settings = _declared_options(scenario, config)
        return cls(learner=str(metadata.get("learner") or "osp"),
                   learner_settings=dict(metadata.get("learner_params") or {}),
                   simulator=str(metadata.get("simulator") or "drake"), scenario=scenario,
                   scenario_settings=settings, cup=None if cup is None else float(cup),
                   seed=int(metadata.get("seed") or 0), rollouts=max(1, int(n_rollouts)),
                   warm_start=tuple(extra.get("warm_start") or ()), model=extra.get("model") or extra.get("gp_model"),
                   workers=int(extra.get("workers") or 1)), False


def _declared_options(scenario: str, config: Mapping[str, Any]) -> dict[str, Any]:
    from .experiment import scenario_options_of
    from .plugins import get_registry

    try:
        declared = scenario_options_of(get_registry().get("scenarios", scenario).factory)
    except BeerpongError:  # not installed here: its options are not known
        return {}
    return {k: v for k, v in config.items() if k in declared}


_EXAMPLES = {"learner": "osp", "simulator": "drake", "scenario": "static"}


def settings_from_pairs(items: Iterable[Any], name: str) -> dict[str, str]:
    """``["key=value", ...]`` as ``{key: "value"}`` (typed when the run is assembled); a repeated key is refused.

    ``name``: the spec's field they are for (``"learner_settings"``, ``"simulator_settings"`` or
    ``"scenario_settings"``), which names the command-line option in the errors.  A spec given such a list
    for one of those fields reads it with this.
    """
    out: dict[str, str] = {}
    option = {"learner_settings": "--set", "simulator_settings": "--sim-set",
              "scenario_settings": "--scenario-set"}[name]
    for item in items:
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{option} {item!r} is not of the form key=value", f"write {option} key=value")
        if key in out:
            raise ConfigError(f"{option} {key} is given twice", "give each setting once (keep one of the values)")
        out[key] = value
    return out
