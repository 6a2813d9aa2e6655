"""What a bench runs: :class:`BenchSpec` (the protocol) and its :class:`Trial` list, one run spec each.

A bench is learners x trials of one scenario on one simulator.  Trial ``i``
has the seed ``seed * 1000 + i`` (the initialisation, learner and scenario
seed) and a cup: the given ``cups`` in turn, or (``"random"``) one drawn
from U[cup_range] by ``(seed, i)``, or (``"none"``) none, the scenario
starting where it would (the simulator's default cup).  Every learner of a
trial gets the same seed and cup; each learner has its budget, in updates or
in rollouts.  A trial is a :class:`~beerpong_core.spec.RunSpec`
(:attr:`Trial.spec`), run as ``bp learn`` runs one.

The paper's experiments are presets of it: :func:`paper_static` (section
3.2, figure 5: 20 trials at cups drawn from U[2, 3.7] m; FD and PoWER 30
parameter updates, OSP 50 iterations, :data:`PAPER_UPDATES`) and
:func:`paper_shifting` (figure 6: the shifting cup, a new distance every
``every`` rollouts, every cup drawn by the scenario, ``rollouts`` rollouts).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..spec import RunSpec

__all__ = ["BenchSpec", "Trial", "PAPER_UPDATES", "DEFAULT_UPDATES", "PAPER_CUPS", "paper_static", "paper_shifting",
           "quick_spec"]

#: The paper's budgets (section 3.2), in learner updates.
PAPER_UPDATES = {"fd": 30, "power": 30, "osp": 50}
#: The budget of a learner :data:`PAPER_UPDATES` does not name, and of every learner of a bench that names none.
DEFAULT_UPDATES = 30
#: The paper's cup range (m).
PAPER_CUPS = (2.0, 3.7)
#: The paper's shifting cup: rollouts per trial and rollouts between moves.
PAPER_SHIFTING = {"rollouts": 100, "every": 10}

_BUDGETS = ("updates", "rollouts")


@dataclass(frozen=True)
class Trial:
    """One learning run of a bench: its ``index`` (from 0; the same for every learner) and its run ``spec``."""

    index: int
    spec: RunSpec

    @property
    def key(self) -> str:
        """A stable id within the bench: what resume matches stored runs by."""
        return f"{self.spec.learner}/{self.index}"

    @property
    def learner(self) -> str:
        return self.spec.learner

    @property
    def seed(self) -> int:
        return self.spec.seed

    @property
    def cup(self) -> float | None:
        """The cup the trial starts from (m), or None: the scenario's own start (the simulator's default cup)."""
        return self.spec.cup

    def run_spec(self) -> RunSpec:
        """The trial as a run (what :func:`beerpong_core.experiment.run` runs)."""
        return self.spec

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "spec": self.spec.to_dict()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Trial:
        return cls(int(d["index"]), RunSpec.from_dict(d["spec"]))


@dataclass(frozen=True)
class BenchSpec:
    """A bench's protocol (see the module docstring); :meth:`trials_list` expands it.

    ``budgets``: learner -> ``{"updates": n}`` or ``{"rollouts": n}``; a learner it does not name gets
    :data:`PAPER_UPDATES`' budget, else :data:`DEFAULT_UPDATES` updates (filled in, so the stored protocol
    names every budget).  ``cups``: ``"random"`` (U[``cup_range``] from the seed; ``cup_range`` None: the
    simulator's range, :meth:`resolved`), ``"none"``, or distances for the trials in turn.  ``learner_settings``:
    learner -> hyperparameters; ``scenario_settings``, ``simulator_settings``: typed values; ``warm_start``: store
    paths every trial starts from.
    """

    learners: tuple[str, ...] = ("fd", "power", "osp")
    trials: int = 20
    scenario: str = "static"
    scenario_settings: Mapping[str, Any] = field(default_factory=dict)
    simulator: str = "drake"
    simulator_settings: Mapping[str, Any] = field(default_factory=dict)
    cups: tuple[float, ...] | str = "random"
    cup_range: tuple[float, float] | None = None
    seed: int = 0
    budgets: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    learner_settings: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    warm_start: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "learners", tuple(self.learners))
        if not self.learners:
            raise ConfigError("no learners named", "give --learners fd,power,osp (bp plugins lists them)")
        if len(set(self.learners)) != len(self.learners):
            raise ConfigError(f"a learner is named twice in {','.join(self.learners)}", "name each learner once")
        if not _is_int(self.trials) or self.trials < 1:
            raise ConfigError(f"--trials must be >= 1, got {self.trials}", "use --trials 20 (the paper's)")
        if not _is_int(self.seed) or self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}", "use --seed 0, 1, 2, ...")
        set_(self, "cups", _checked_cups(self.cups))
        if self.cup_range is not None:
            low, high = (float(x) for x in self.cup_range)
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ConfigError(f"--cup-range {low:g}:{high:g} is not a range of distances",
                                  "give LOW:HIGH with LOW <= HIGH, e.g. --cup-range 2:3.7")
            set_(self, "cup_range", (low, high))
        budgets: dict[str, dict[str, int]] = {}
        for name, budget in dict(self.budgets).items():
            what, n = _one_budget(name, budget)
            if name not in self.learners:
                raise ConfigError(f"--budget-{what} names {name!r}, which is not among --learners "
                                  f"{','.join(self.learners)}", "budget only the learners the bench runs")
            budgets[name] = {what: n}
        for name in self.learners:
            budgets.setdefault(name, {"updates": PAPER_UPDATES.get(name, DEFAULT_UPDATES)})
        set_(self, "budgets", {name: budgets[name] for name in self.learners})
        for name in self.learner_settings:
            if name not in self.learners:
                raise ConfigError(f"settings are given for {name!r}, which is not among the learners "
                                  f"{','.join(self.learners)}", "set hyperparameters of the bench's learners only")
        set_(self, "learner_settings", {k: dict(v) for k, v in self.learner_settings.items()})
        set_(self, "scenario_settings", dict(self.scenario_settings))
        set_(self, "simulator_settings", dict(self.simulator_settings))
        set_(self, "warm_start", tuple(str(p) for p in self.warm_start))

    # ------------------------------------------------------------------ trials
    @property
    def needs_cup_range(self) -> bool:
        """Whether the trials' cups are drawn from the simulator's cup range, not known yet (:meth:`resolved`)."""
        return self.cups == "random" and self.cup_range is None

    def resolved(self, simulator_cup_range: tuple[float, float]) -> BenchSpec:
        """The spec with ``cup_range`` the simulator's when it gave none (the range its random cups come from)."""
        if self.cup_range is not None:
            return self
        return BenchSpec(**{**self._fields(), "cup_range": tuple(float(x) for x in simulator_cup_range)})

    def trial_cup(self, index: int) -> float | None:
        """The cup of trial ``index``: the given cups in turn, U[cup_range] from (seed, index), or None."""
        if self.cups == "none":
            return None
        if self.cups != "random":
            return float(self.cups[index % len(self.cups)])
        if self.cup_range is None:
            raise ConfigError("the bench's cups are drawn from the simulator's cup range, which is not known yet",
                              "call BenchSpec.resolved(simulator.cup_range) first, or give cup_range")
        low, high = self.cup_range
        return round(float(np.random.default_rng([self.seed, index]).uniform(low, high)), 4)

    def trial_seed(self, index: int) -> int:
        return int(self.seed) * 1000 + int(index)

    def trials_list(self) -> list[Trial]:
        """Every trial, learner by learner, in index order."""
        cups = [self.trial_cup(i) for i in range(self.trials)]
        return [Trial(i, RunSpec(learner=learner, learner_settings=dict(self.learner_settings.get(learner, {})),
                                 simulator=self.simulator, simulator_settings=dict(self.simulator_settings),
                                 scenario=self.scenario, scenario_settings=dict(self.scenario_settings), cup=cups[i],
                                 seed=self.trial_seed(i), warm_start=self.warm_start,
                                 updates=self.budgets[learner].get("updates"),
                                 rollouts=self.budgets[learner].get("rollouts")))
                for learner in self.learners for i in range(self.trials)]

    # ------------------------------------------------------------------- forms
    def _fields(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["learners"] = list(self.learners)
        d["cups"] = self.cups if isinstance(self.cups, str) else list(self.cups)
        d["cup_range"] = None if self.cup_range is None else list(self.cup_range)
        d["warm_start"] = list(self.warm_start)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BenchSpec:
        """The spec :meth:`to_dict` gave; a :class:`ConfigError` for any other dict (a bench of another version)."""
        known = set(cls.__dataclass_fields__)
        if not isinstance(d, Mapping) or set(d) - known or "learners" not in d:
            raise ConfigError("not a bench protocol of this beerpong version "
                              f"(fields {', '.join(sorted(d)) if isinstance(d, Mapping) else type(d).__name__})",
                              "run the bench again with this version, into another --out")
        d = dict(d)
        d["learners"] = tuple(d["learners"])
        if isinstance(d.get("cups"), list):
            d["cups"] = tuple(d["cups"])
        if d.get("cup_range") is not None:
            d["cup_range"] = tuple(d["cup_range"])
        d["warm_start"] = tuple(d.get("warm_start", ()))
        return cls(**d)

    def fingerprint(self) -> str:
        """A hash of the protocol: a resumed bench must have the same one."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def describe(self) -> str:
        """``learner x trials on scenario``, for progress lines and errors."""
        return f"{self.scenario}, learners {','.join(self.learners)}, {self.trials} trials"


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _checked_cups(cups: Any) -> tuple[float, ...] | str:
    if cups is None:
        return "random"
    if isinstance(cups, str):
        if cups.strip().lower() in ("random", "none"):
            return cups.strip().lower()
        raise ConfigError(f"--cups {cups!r} is neither distances in metres, 'random' nor 'none'",
                          "write --cups 2.5 --cups 3.1 (repeatable), --cups random or --cups none")
    values = tuple(cups)
    if not values:
        raise ConfigError("no cups given", "give --cups 2.5 (repeatable), --cups random or --cups none")
    out = []
    for c in values:
        if isinstance(c, bool) or not isinstance(c, (int, float, np.floating, np.integer)) or not math.isfinite(c):
            raise ConfigError(f"--cups {c!r} is not a distance in metres", "write --cups 2.5 --cups 3.1")
        out.append(float(c))
    return tuple(out)


def _one_budget(name: str, budget: Any) -> tuple[str, int]:
    items = list(dict(budget).items()) if isinstance(budget, Mapping) else []
    if len(items) != 1 or items[0][0] not in _BUDGETS:
        raise ConfigError(f"the budget of {name!r} is {budget!r}, not one of updates or rollouts",
                          f"give --budget-updates {name}=N or --budget-rollouts {name}=N, once")
    what, n = items[0]
    if not _is_int(n) or n < 1:
        raise ConfigError(f"--budget-{what} {name}={n}: must be an integer >= 1", f"use {name}=30")
    return what, int(n)


# ----------------------------------------------------------------------------------------------- presets
def paper_static(learners: Sequence[str] = ("fd", "power", "osp"), *, trials: int = 20, seed: int = 0,
                 cups: tuple[float, ...] | str = "random", budget_updates: Mapping[str, int] | None = None,
                 **more: Any) -> BenchSpec:
    """``bp bench static``: the static scenario at cups drawn from the paper's U[2, 3.7] m, the paper's update
    budgets (:data:`PAPER_UPDATES`) unless ``budget_updates`` says otherwise."""
    budgets = {name: {"updates": int(n)} for name, n in (budget_updates or {}).items()}
    return BenchSpec(learners=tuple(learners), trials=trials, scenario="static", cups=cups, cup_range=PAPER_CUPS,
                     seed=seed, budgets=budgets, **more)


def paper_shifting(learners: Sequence[str] = ("osp",), *, trials: int = 10, seed: int = 0,
                   rollouts: int = PAPER_SHIFTING["rollouts"], every: int = PAPER_SHIFTING["every"],
                   **more: Any) -> BenchSpec:
    """``bp bench shifting``: the shifting scenario, a new cup every ``every`` rollouts, every cup drawn by the
    scenario (``draw_first``), ``rollouts`` rollouts for every learner."""
    if not _is_int(rollouts) or not _is_int(every) or rollouts < 1 or every < 1:
        raise ConfigError(f"--rollouts and --every must be >= 1, got {rollouts} and {every}",
                          "use --rollouts 100 --every 10 (the paper's)")
    return BenchSpec(learners=tuple(learners), trials=trials, scenario="shifting",
                     scenario_settings={"every": int(every), "draw_first": True}, cups="none", seed=seed,
                     budgets={name: {"rollouts": int(rollouts)} for name in learners}, **more)


def quick_spec(kind: str, learners: Sequence[str] | None = None, seed: int = 0, **overrides: Any) -> BenchSpec:
    """The miniature of a preset behind ``--quick`` (``kind``: ``"static"`` or ``"shifting"``).

    Static: FD, PoWER and OSP at least, 6 trials; FD 8 updates (160
    rollouts), PoWER 10 (100), OSP 25 iterations, any other learner 10
    updates: long enough for every learner to succeed in most trials (seed 0:
    6 of 6 each, median first success OSP 8, PoWER 14, FD 26; seed 1: PoWER 5
    of 6), and about 70 s of trials on a 2-core machine, so that the ~5 s a
    bench spends on starting and on its figures is a small part.
    Shifting: OSP, 2 trials of 20 rollouts, the cup moving every 5.
    """
    if kind == "static":
        names = tuple(learners) if learners else ("fd", "power", "osp")
        budgets = {"fd": 8, "power": 10, "osp": 25}
        options: dict[str, Any] = dict(trials=6, budget_updates={k: budgets.get(k, 10) for k in names})
        options.update(overrides)
        return paper_static(names, seed=seed, **options)
    if kind == "shifting":
        options = dict(trials=2, rollouts=20, every=5)
        options.update(overrides)
        return paper_shifting(tuple(learners) if learners else ("osp",), seed=seed, **options)
    raise ConfigError(f"no quick bench {kind!r}", "use static or shifting")
