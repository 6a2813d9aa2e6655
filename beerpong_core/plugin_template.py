"""``bp plugins new``: a complete third-party plugin distribution, written from the templates below.

:func:`write_plugin` writes, for a plugin ``NAME`` of one kind (``learner``,
``scenario`` or ``simulator``), the directory ``beerpong-NAME/``::

    pyproject.toml            the distribution, with the ``beerpong`` entry point NAME
    README.md                 how to install, check and run it
    beerpong_NAME/__init__.py the hook that registers it (lazily: bp --help stays fast)
    beerpong_NAME/KIND.py     a small working plugin of that kind, to edit
    tests/test_NAME.py        the conformance kit, one test per check, and the entry point
    .github/workflows/test.yml  a CI example that runs those tests

Installed as it is (``pip install -e beerpong-NAME``), it is listed by ``bp
plugins``, passes ``bp plugins --check`` and runs in ``bp learn``.  The
templates are kept here as strings, filled with :class:`string.Template`: a
plugin kit that works offline and has no dependency beyond the standard
library (cookiecutter or copier would add one for six files).
"""

from __future__ import annotations

import re
from pathlib import Path
from string import Template

from .errors import ConfigError

__all__ = ["KINDS", "write_plugin"]

KINDS = ("learner", "scenario", "simulator")

_NAME = re.compile(r"^[a-z][a-z0-9]*(?:[-_][a-z0-9]+)*$")

_PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "beerpong-$name"
version = "0.1.0"
description = "beerpong plugin: the $kind $name"
readme = "README.md"
requires-python = ">=3.11"
dependencies = ["beerpong-core>=0.1"]

[project.optional-dependencies]
test = ["pytest>=7"]

# bp finds the plugin through this entry point: the module's hooks register it
[project.entry-points.beerpong]
$name = "$module"

[tool.setuptools]
packages = ["$module"]
"""

_README = """\
# beerpong-$name

A $kind plugin for [beerpong](https://github.com/beerpong/beerpong), made by `bp plugins new`.

```bash
pip install -e .                 # registers the $kind through the entry point "$name"
bp plugins                       # lists it
bp plugins --check --only $name  # the conformance kit on it
$run
pip install -e '.[test]' && python -m pytest -q   # the kit as tests, one per check
```

Edit `$module/$kind.py`; the hook in `$module/__init__.py` registers it.  The contract
(protocols, hooks, the kit) is in beerpong's `docs/plugins.md`.
"""

_INIT = """\
\"\"\"beerpong-$name: the $kind $name, registered through the ``beerpong`` entry point ``$name``.

The class is imported only when a command needs it (:class:`beerpong_core.plugins.Lazy`).
\"\"\"

from __future__ import annotations

from beerpong_core.hookspecs import hookimpl
from beerpong_core.plugins import Lazy

__version__ = "0.1.0"


@hookimpl
def bp_register_${kind}s(register) -> None:
    register("$name", Lazy("$module.$kind:$cls"), description="$description")
"""

_LEARNER = """\
\"\"\"$cls: a (1 + lambda) hill climber on the reward, a starting point for a learner.

Each ``ask`` throws ``n_samples`` perturbations ``N(0, std^2)`` of the best
parameters so far; the best throw of a batch becomes the new centre if it
beat the best so far, else ``std`` shrinks by ``shrink``.
\"\"\"

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from beerpong_core.learner import BaseLearner
from beerpong_core.rollout import Rollout


@dataclass(eq=False, repr=False)
class $cls(BaseLearner):
    name: ClassVar[str] = "$name"

    n_samples: int = 8  # hyperparameters: typed fields with defaults (bp learn --set n_samples=...)
    std: float = 0.1
    shrink: float = 0.7

    def __post_init__(self) -> None:
        self._check_positive(n_samples=self.n_samples, std=self.std, shrink=self.shrink)

    @property
    def batch_size(self) -> int:
        return int(self.n_samples)

    def _setup(self) -> None:  # learned state: attributes ending in _
        self.std_ = float(self.std)
        self.best_reward_ = -np.inf

    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        eps = self.std_ * self.rng_.standard_normal((self.n_samples, self.n_params_))
        return self.clip(self.theta_ + eps)  # (n_samples, n_params)

    def _update(self, rollouts: list[Rollout]) -> None:  # may be a prefix of the batch
        best = max(rollouts, key=lambda r: r.reward)
        if best.reward > self.best_reward_:
            self.best_reward_, self.theta_ = best.reward, np.array(best.parameters, dtype=float)
        else:
            self.std_ *= self.shrink
"""

_SCENARIO = """\
\"\"\"$cls: the cup alternates between the near and the far quarter of the range, a starting point for a scenario.
\"\"\"

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from beerpong_core.errors import ConfigError


class $cls:
    name = "$name"
    options: Mapping[str, Any] = {"every": int}  # what --scenario-set accepts, with its type

    def __init__(self, cup: float | None = None, cup_range: tuple[float, float] = (2.0, 3.7), seed: int = 0,
                 every: int = 10) -> None:
        low, high = (float(x) for x in cup_range)
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ConfigError(f"$name: bad cup range {cup_range!r}", "give two numbers low <= high")
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ConfigError(f"$name: every must be a positive integer, got {every!r}", "use --scenario-set every=10")
        self.near, self.far = low + 0.25 * (high - low), low + 0.75 * (high - low)
        self.every = every

    def cup_distance(self, k: int) -> float:
        \"\"\"The cup's distance (m) for rollout ``k`` (0-based).\"\"\"
        return self.near if (k // self.every) % 2 == 0 else self.far

    def config(self) -> Mapping[str, Any]:
        return {"near": self.near, "far": self.far, "every": self.every}
"""

_SIMULATOR = """\
\"\"\"$cls: a ball thrown from a fixed point, bouncing once on a table, a starting point for a simulator.

Two parameters, the launch speed (m/s) and angle (rad); the flight is a
parabola in closed form and the table bounce keeps ``restitution`` of the
vertical speed.  ``d2`` is where the second contact comes down; the reward is
Gaussian in ``d2 - cup`` and a success is a second contact within the cup's
radius.
\"\"\"

from __future__ import annotations

import math
from typing import Any

import numpy as np

from beerpong_core.errors import ConfigError
from beerpong_core.rollout import Bounce, Rollout

G = 9.81


class $cls:
    name = "$name"
    n_params = 2
    cup_range = (2.0, 3.7)
    default_cup = 2.8

    def __init__(self, restitution: float = 0.9, height: float = 1.5, table: float = 0.8,
                 cup_radius: float = 0.04) -> None:
        if not 0.0 < restitution <= 1.0:
            raise ConfigError(f"$name: restitution must be in (0, 1], got {restitution!r}", "use restitution=0.9")
        self.restitution, self.height, self.table, self.cup_radius = restitution, height, table, cup_radius

    def config(self) -> dict[str, Any]:  # everything that determines the physics: hashed into every stored run
        return {"restitution": self.restitution, "height": self.height, "table": self.table,
                "cup_radius": self.cup_radius}

    def cup_position(self, distance: float) -> np.ndarray:
        low, high = self.cup_range
        if not (math.isfinite(distance) and low - 1e-9 <= distance <= high + 1e-9):
            raise ConfigError(f"cup distance {distance!r} m is outside [{low}, {high}] m",
                              f"choose a cup distance between {low} and {high} m")
        return np.array([0.0, float(distance), self.table])

    def initial_parameters(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([3.0, 0.3]) + rng.uniform(-0.2, 0.2, 2)

    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([0.5, -0.5]), np.array([8.0, 1.2])

    def simulate(self, params: np.ndarray, cup_position: np.ndarray, *, record_trajectory: bool = False) -> Rollout:
        p = np.asarray(params, dtype=float)
        if p.shape != (self.n_params,) or not np.all(np.isfinite(p)):
            return Rollout(parameters=p if p.shape == (self.n_params,) else np.full(self.n_params, np.nan),
                           cup_position=cup_position, reward=0.0, status="invalid_parameters")
        speed, angle = p
        vy, vz = speed * math.cos(angle), speed * math.sin(angle)
        drop = self.height - self.table
        t1 = (vz + math.sqrt(vz * vz + 2 * G * drop)) / G  # the first contact with the table
        y1 = vy * t1
        vz1 = self.restitution * (G * t1 - vz)  # up after the bounce
        t2 = t1 + 2 * vz1 / G
        d2 = y1 + vy * (t2 - t1)
        target = float(cup_position[1])
        bounces = (Bounce(t1, np.array([0.0, y1, self.table]), "table"),
                   Bounce(t2, np.array([0.0, d2, self.table]), "table"))
        reward = math.exp(-((d2 - target) ** 2) / (2 * 0.05**2))
        return Rollout(parameters=p, cup_position=cup_position, reward=reward, bounces=bounces,
                       success=abs(d2 - target) < self.cup_radius, release_time=0.0,
                       release_position=np.array([0.0, 0.0, self.height]), release_velocity=np.array([0.0, vy, vz]),
                       final_position=np.array([0.0, d2, self.table]), end_time=t2)
"""

_TEST = """\
\"\"\"The conformance kit on $cls (one test per check) and its entry point.\"\"\"

from __future__ import annotations

from beerpong_core.plugins import get_registry, resolve
from beerpong_core.testing import parametrize_with_checks

from $module.$kind import $cls


@parametrize_with_checks(${kind}s=[$cls])
def test_conformance(check):
    check()


def test_registered_through_the_entry_point():
    entry = get_registry().of("${kind}s")["$name"]
    assert entry.distribution == "beerpong-$name"
    assert resolve(entry.factory) is $cls
"""

_CI = """\
name: test
on: [push, pull_request]
jobs:
  test:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - run: pip install -e '.[test]'
      - run: python -m pytest -q
      - run: bp plugins --check --only $name
"""

_SOURCES = {"learner": _LEARNER, "scenario": _SCENARIO, "simulator": _SIMULATOR}
_DESCRIPTIONS = {"learner": "a (1 + lambda) hill climber on the reward",
                 "scenario": "the cup alternates between the near and the far quarter of the range",
                 "simulator": "a ball thrown from a point, bouncing once on a table (closed form)"}
_RUN = {"learner": "bp learn --plugin $name --rollouts 40         # on the default simulator",
        "scenario": "bp learn --plugin osp --scenario $name --rollouts 40",
        "simulator": "bp learn --plugin osp --sim $name --rollouts 20"}


def write_plugin(name: str, kind: str, directory: str | Path = ".") -> Path:
    """Write the distribution ``beerpong-NAME/`` for a plugin of ``kind`` under ``directory``; return its path.

    Refuses a name that is not a lowercase identifier (letters, digits, ``-`` or ``_`` between them), an
    unknown kind, and a directory that exists already (nothing is overwritten).
    """
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{name!r} is not a plugin name: lowercase letters and digits, '-' or '_' between them",
                          "e.g. bp plugins new hill-climb --kind learner")
    if kind not in KINDS:
        raise ConfigError(f"unknown plugin kind {kind!r}", f"use --kind {' or '.join(KINDS)}")
    module = "beerpong_" + name.replace("-", "_")
    cls = "".join(part.capitalize() for part in re.split(r"[-_]", name)) + kind.capitalize()
    root = Path(directory) / f"beerpong-{name}"
    if root.exists():
        raise ConfigError(f"{root} exists already: bp plugins new writes a new directory only",
                          "choose another --dir or name, or remove the directory")
    values = {"name": name, "kind": kind, "module": module, "cls": cls, "description": _DESCRIPTIONS[kind]}
    values["run"] = Template(_RUN[kind]).substitute(values)
    files = {"pyproject.toml": _PYPROJECT, "README.md": _README, f"{module}/__init__.py": _INIT,
             f"{module}/{kind}.py": _SOURCES[kind], f"tests/test_{module[len('beerpong_'):]}.py": _TEST,
             ".github/workflows/test.yml": _CI}
    try:
        for rel, text in files.items():
            path = root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(Template(text).substitute(values))
    except OSError as exc:
        raise ConfigError(f"cannot write the plugin under {root}: {exc.strerror or exc}",
                          "choose a writable --dir with free space") from None
    return root
