"""The built-in scenarios, registered as a plugin like any other.

* ``static``: the cup stays at one distance for the whole run.
* ``shifting``: the paper's shifting cup (sections 1.3 and 3.2): a new cup
  distance drawn from U[low, high] every ``every`` rollouts (10 by default),
  seeded.  The first block is at the given ``cup`` (``--cup``, else the
  simulator's default), so a shifting run can start where a static run
  stood, unless ``draw_first`` (the benches' shifting trials, the gymnasium
  environment): then its cup is drawn too.  Options (``bp learn
  --scenario-set key=value``): ``every``, ``low``, ``high`` (default: the
  simulator's cup range), ``draw_first``.

Both are pure functions of the rollout index: ``cup_distance(k)`` for any
``k`` in any order gives the same answer, so a run can be replayed.

A scenario factory is called as ``factory(cup=..., cup_range=..., seed=...,
**options)``: ``cup`` is ``--cup`` or the simulator's default, ``cup_range``
the simulator's, ``seed`` the run's; ``options`` are the user's settings,
checked against the factory's ``options`` attribute (name -> type) first.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .errors import ConfigError
from .hookspecs import hookimpl

__all__ = ["StaticScenario", "ShiftingScenario"]


class StaticScenario:
    name = "static"
    options: Mapping[str, Any] = {}

    def __init__(self, cup: float, cup_range: tuple[float, float] | None = None, seed: int = 0) -> None:
        if cup is None or not math.isfinite(cup):
            raise ConfigError(f"the static scenario needs a finite cup distance, got {cup!r}", "pass --cup METRES")
        self.cup = float(cup)

    def cup_distance(self, k: int) -> float:
        return self.cup

    def config(self) -> Mapping[str, Any]:
        return {"cup": self.cup}


class ShiftingScenario:
    name = "shifting"
    options: Mapping[str, Any] = {"every": int, "low": float | None, "high": float | None, "draw_first": bool}

    def __init__(self, cup: float | None = None, cup_range: tuple[float, float] = (2.0, 3.7), every: int = 10,
                 seed: int = 0, first_cup: float | None = None, low: float | None = None,
                 high: float | None = None, draw_first: bool = False) -> None:
        try:
            range_low, range_high = (float(x) for x in cup_range)
        except (TypeError, ValueError):
            raise ConfigError(f"bad cup range {cup_range!r}", "give two numbers (low, high)") from None
        low = range_low if low is None else float(low)
        high = range_high if high is None else float(high)
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ConfigError(f"bad cup range ({low}, {high})",
                              "give low <= high (--scenario-set low=2.2 --scenario-set high=3.4)")
        if low < range_low - 1e-9 or high > range_high + 1e-9:
            raise ConfigError(f"the shifting range [{low}, {high}] m leaves the simulator's cup range "
                              f"[{range_low}, {range_high}] m",
                              f"choose low and high within [{range_low}, {range_high}]")
        if isinstance(every, bool) or int(every) != every or int(every) < 1:
            raise ConfigError(f"the cup must move every >= 1 rollouts, got {every}", "use --scenario-set every=10")
        self.low, self.high, self.every, self.seed = low, high, int(every), int(seed)
        self.first_cup = None if draw_first else (first_cup if first_cup is not None else cup)

    def cup_distance(self, k: int) -> float:
        block = int(k) // self.every
        if block == 0 and self.first_cup is not None:
            return float(self.first_cup)
        # one independent stream per block: the schedule does not depend on the order of queries
        import numpy as np  # here, not at the top: bp --help loads this plugin

        rng = np.random.default_rng([self.seed, block])
        return float(rng.uniform(self.low, self.high))

    def config(self) -> Mapping[str, Any]:
        return {"low": self.low, "high": self.high, "every": self.every, "seed": self.seed,
                "first_cup": self.first_cup}


@hookimpl
def bp_register_scenarios(register) -> None:
    register("static", StaticScenario, description="the cup stays where it is")
    register("shifting", ShiftingScenario,
             description="the paper's shifting cup: a new U[low, high] distance every N rollouts")
