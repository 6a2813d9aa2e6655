"""What a bench runs: :class:`BenchSpec` (the protocol) and its :class:`Trial` list.

The paper's section 3.2 protocol (``kind="static"``): 20 trials, each with a
cup drawn from U[2, 3.7] m by the bench seed; every learner of a trial gets
the same cup and initialisation seed; FD and PoWER run 30 parameter updates,
OSP 50 iterations (one rollout each).  A learner the table below does not
name gets :data:`DEFAULT_UPDATES`.  ``kind="shifting"`` (figure 6): the
paper's shifting cup, a new U[low, high] cup every ``every`` rollouts for
``rollouts`` rollouts, the first cup drawn too.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from ..spec import RunSpec

__all__ = ["BenchSpec", "Trial", "PAPER_UPDATES", "DEFAULT_UPDATES", "quick_spec"]

#: The paper's budgets (section 3.2), in learner updates.
PAPER_UPDATES = {"fd": 30, "power": 30, "osp": 50}
#: The budget of a learner :data:`PAPER_UPDATES` does not name.
DEFAULT_UPDATES = 30
#: The paper's cup range (m).
PAPER_CUPS = (2.0, 3.7)


@dataclass(frozen=True)
class Trial:
    """One learning run: ``learner`` at ``cup`` (static) or on a seeded cup schedule (shifting)."""

    kind: str  # "static" or "shifting"
    learner: str
    index: int  # the trial's number within the bench, from 0
    seed: int  # the initialisation, learner and scenario seed
    cup: float | None  # m (static); None (shifting: the scenario draws every cup)
    n_updates: int | None = None  # static budget
    n_rollouts: int | None = None  # shifting budget
    every: int | None = None  # shifting: rollouts between moves
    learner_settings: Mapping[str, Any] = field(default_factory=dict)
    warm_start: tuple[str, ...] = ()

    @property
    def key(self) -> str:
        """A stable id: what resume matches stored runs by."""
        return f"{self.kind}/{self.learner}/{self.index}"

    def run_spec(self, simulator: str = "drake") -> RunSpec:
        """The trial as a run (:class:`~beerpong_core.spec.RunSpec`): static at its cup for ``n_updates``, or
        the shifting cup, every cup drawn, for ``n_rollouts``."""
        common = dict(learner=self.learner, learner_settings=dict(self.learner_settings), simulator=simulator,
                      seed=self.seed, warm_start=tuple(self.warm_start))
        if self.kind == "static":
            return RunSpec(scenario="static", cup=self.cup, updates=self.n_updates, **common)
        return RunSpec(scenario="shifting", scenario_settings={"every": int(self.every or 10), "draw_first": True},
                       rollouts=self.n_rollouts, **common)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["learner_settings"] = dict(self.learner_settings)
        d["warm_start"] = list(self.warm_start)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Trial":
        d = dict(d)
        d["warm_start"] = tuple(d.get("warm_start", ()))
        return cls(**d)


@dataclass(frozen=True)
class BenchSpec:
    """A bench's protocol; :meth:`trials` expands it."""

    kind: str = "static"
    learners: tuple[str, ...] = ("fd", "power", "osp")
    trials: int = 20
    cups: tuple[float, ...] | None = None  # None: random, U[cup_range] from the seed
    cup_range: tuple[float, float] = PAPER_CUPS
    seed: int = 0
    budget_updates: Mapping[str, int] = field(default_factory=dict)  # learner -> updates (static)
    rollouts: int = 100  # shifting
    every: int = 10  # shifting
    learner_settings: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    warm_start: tuple[str, ...] = ()
    simulator: str = "drake"

    def __post_init__(self) -> None:
        if self.kind not in ("static", "shifting"):
            raise ConfigError(f"unknown bench kind {self.kind!r}", "use static or shifting")
        if not self.learners:
            raise ConfigError("no learners named", "give --learners fd,power,osp (bp plugins lists them)")
        if len(set(self.learners)) != len(self.learners):
            raise ConfigError(f"a learner is named twice in {','.join(self.learners)}", "name each learner once")
        if self.trials < 1:
            raise ConfigError(f"--trials must be >= 1, got {self.trials}", "use --trials 20 (the paper's)")
        if self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}", "use --seed 0, 1, 2, ...")
        if self.kind == "shifting" and (self.rollouts < 1 or self.every < 1):
            raise ConfigError(f"--rollouts and --every must be >= 1, got {self.rollouts} and {self.every}",
                              "use --rollouts 100 --every 10 (the paper's)")
        for name, n in self.budget_updates.items():
            if name not in self.learners:
                raise ConfigError(f"--budget-updates names {name!r}, which is not among --learners "
                                  f"{','.join(self.learners)}", "budget only the learners the bench runs")
            if int(n) < 1:
                raise ConfigError(f"--budget-updates {name}={n}: must be >= 1", f"use {name}=30")

    def updates_for(self, learner: str) -> int:
        return int(self.budget_updates.get(learner, PAPER_UPDATES.get(learner, DEFAULT_UPDATES)))

    def trial_cup(self, index: int) -> float:
        """The cup of trial ``index`` (static): the given cups in turn, else U[cup_range] from (seed, index)."""
        if self.cups:
            return float(self.cups[index % len(self.cups)])
        low, high = self.cup_range
        return round(float(np.random.default_rng([self.seed, index]).uniform(low, high)), 4)

    def trial_seed(self, index: int) -> int:
        return int(self.seed) * 1000 + int(index)

    def trials_list(self) -> list[Trial]:
        """Every trial, learner by learner, in index order."""
        out = []
        for learner in self.learners:
            for i in range(self.trials):
                settings = dict(self.learner_settings.get(learner, {}))
                if self.kind == "static":
                    out.append(Trial("static", learner, i, self.trial_seed(i), self.trial_cup(i),
                                     n_updates=self.updates_for(learner), learner_settings=settings,
                                     warm_start=tuple(self.warm_start)))
                else:
                    out.append(Trial("shifting", learner, i, self.trial_seed(i), None, n_rollouts=self.rollouts,
                                     every=self.every, learner_settings=settings, warm_start=tuple(self.warm_start)))
        return out

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["learners"] = list(self.learners)
        d["cups"] = None if self.cups is None else list(self.cups)
        d["cup_range"] = list(self.cup_range)
        d["budget_updates"] = dict(self.budget_updates)
        d["learner_settings"] = {k: dict(v) for k, v in self.learner_settings.items()}
        d["warm_start"] = list(self.warm_start)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "BenchSpec":
        d = dict(d)
        d["learners"] = tuple(d["learners"])
        d["cups"] = None if d.get("cups") is None else tuple(d["cups"])
        d["cup_range"] = tuple(d["cup_range"])
        d["warm_start"] = tuple(d.get("warm_start", ()))
        return cls(**d)

    def fingerprint(self) -> str:
        """A hash of the protocol: a resumed bench must have the same one."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def quick_spec(kind: str, learners: Sequence[str] | None = None, seed: int = 0, **overrides: Any) -> BenchSpec:
    """The miniature of the protocol behind ``--quick``: FD, PoWER and OSP at least, few trials, short budgets.

    Static: 6 trials; FD 8 updates (160 rollouts), PoWER 10 (100), OSP 25
    iterations, any other learner 10 updates: long enough for every learner
    to succeed in most trials (seed 0: 6 of 6 each, median first success
    OSP 8, PoWER 14, FD 26; seed 1: PoWER 5 of 6), and about 70 s of trials
    on a 2-core machine, so that the ~5 s a bench spends on starting and on
    its figures is a small part.
    Shifting: OSP, 2 trials of 20 rollouts, the cup moving every 5.
    """
    if kind == "static":
        names = tuple(learners) if learners else ("fd", "power", "osp")
        budgets = {"fd": 8, "power": 10, "osp": 25}
        spec = dict(kind="static", learners=names, trials=6, seed=seed,
                    budget_updates={k: budgets.get(k, 10) for k in names})
    else:
        spec = dict(kind="shifting", learners=tuple(learners) if learners else ("osp",), trials=2, seed=seed,
                    rollouts=20, every=5)
    spec.update(overrides)
    return BenchSpec(**spec)
