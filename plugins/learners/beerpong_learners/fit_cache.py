"""A cache of fitted GP hyperparameters, keyed by what the fit saw.

Fitting a GP's hyperparameters (L-BFGS-B on the log marginal likelihood,
with restarts) costs seconds on a few hundred points; a warm start refits the
same stored data every time it is run.  :class:`FitCache` remembers the
optimum of :meth:`GaussianProcess.fit` for a key made of the training data
``X`` and ``y`` and the start point (each rounded to about nine significant
digits of its largest value: :func:`quantized`), the GP's constructor
arguments (bounds, priors, fixed noise, seed of the restarts), the number of
restarts and the fit code's version.  On the machine that made an entry, the
same inputs give the same optimum, so a hit returns what the fit would have
returned, bit for bit: a learner's results do not depend on whether the cache
was warm.  An entry made on another machine (a shipped file) is found though
the start point's last bits differ there; it is the optimum of a start point
within a billionth of this one's (what that changes in a warm start's first
throw: ``docs/results.md``, "Reproducibility").

Where it lives: ``$BEERPONG_CACHE_DIR/gp-fits/`` if set, else
``$XDG_CACHE_HOME/beerpong/gp-fits/``, else ``~/.cache/beerpong/gp-fits/``;
one small JSON file per fit (``<sha256>.json``, written atomically), at most
:data:`MAX_ENTRIES` of them (the oldest go).  ``BEERPONG_CACHE_DIR=off``
turns it off.  Read-only sources can be added: a JSON file of entries shipped
with a dataset (``datasets/run42.gp-fits.json``, written by
:meth:`FitCache.export`), which ``Experiment`` adds for each warm-start file
that has one beside it.  Only fits on at least :data:`MIN_POINTS` points are
cached: smaller ones are cheaper than a file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FitCache", "MAX_ENTRIES", "MIN_POINTS", "default_cache_dir", "quantized"]

MIN_POINTS = 100
MAX_ENTRIES = 5000
VERSION = 2  # bump when GaussianProcess's optimisation changes what a fit returns, or the key's form changes
KEY_DIGITS = 9  # the keys' values are rounded to about this many significant digits of the largest (quantized)


def quantized(a: np.ndarray, digits: int = KEY_DIGITS) -> tuple[int, np.ndarray]:
    """``(e, n)``: ``a`` on a grid of step ``2**e``, the power of two nearest below ``10**-digits * max|a|``.

    The cache's keys hash these integers, not the floats' bits.  A fit's inputs
    computed on another CPU can differ in their last bits (numpy's and the C
    library's SIMD paths): the start point derived from the data, e.g.
    ``log(mean(y**2)) = -2.2e-16`` on one machine and ``0.0`` on another; on a
    grid of ``1e-9`` times the largest value both are the same integer, so the
    shipped fits of ``datasets/run42.gp-fits.json`` are found on any machine.  A
    value that falls within its drift of a grid line's midpoint can still
    round apart: a miss (the fit is computed), never a wrong hit, with a
    probability of about ``drift / step`` per value (1e-7 for a drift of 1e-16).
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    biggest = float(np.max(np.abs(a))) if a.size else 0.0
    if not math.isfinite(biggest):
        raise ValueError("the GP's data are not finite")
    exponent = math.floor(math.log2(biggest * 10.0**-digits)) if biggest > 0 else 0
    return exponent, np.rint(np.ldexp(a, -exponent)).astype(np.int64)


def default_cache_dir() -> Path | None:
    """The cache directory the environment names (module docstring), or None when it is turned off."""
    explicit = os.environ.get("BEERPONG_CACHE_DIR")
    if explicit is not None:
        return None if explicit.strip().lower() in ("", "off", "0", "none") else Path(explicit) / "gp-fits"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "beerpong" / "gp-fits"


class FitCache:
    """See the module docstring.  ``directory=None``: read-only sources only (or nothing)."""

    def __init__(self, directory: str | os.PathLike | None = None) -> None:
        self.directory = None if directory is None else Path(directory)
        self._sources: dict[str, list[float]] = {}
        self.hits = 0
        self.misses = 0
        self.seen: dict[str, list[float]] = {}  # key -> optimum of every fit looked up or stored here

    @classmethod
    def default(cls) -> FitCache:
        return cls(default_cache_dir())

    # ----------------------------------------------------------------- keys
    @staticmethod
    def key(X: np.ndarray, y: np.ndarray, params: dict[str, Any], start: np.ndarray, n_restarts: int) -> str:
        """The entry's name: a hash of the data, the start point (each rounded: :func:`quantized`), the GP's
        settings, the number of restarts and :data:`VERSION`."""
        h = hashlib.sha256()
        h.update(f"beerpong-gp-fit/{VERSION}/".encode())
        for a in (X, y, start):
            exponent, grid = quantized(a)
            h.update(repr((grid.shape, exponent)).encode())
            h.update(grid.tobytes())
        h.update(json.dumps(params, sort_keys=True, default=repr).encode())
        h.update(str(int(n_restarts)).encode())
        return h.hexdigest()

    # --------------------------------------------------------------- lookup
    def get(self, key: str) -> np.ndarray | None:
        value = self._sources.get(key)
        if value is None and self.directory is not None:
            try:
                value = json.loads((self.directory / f"{key}.json").read_text())["optimum"]
            except (OSError, ValueError, KeyError, TypeError):
                value = None
        if value is None:
            self.misses += 1
            return None
        self.hits += 1
        self.seen[key] = list(value)
        return np.asarray(value, dtype=float)

    def put(self, key: str, optimum: np.ndarray) -> None:
        value = [float(x) for x in np.asarray(optimum, dtype=float)]
        self.seen[key] = value
        if self.directory is None:
            return
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            tmp = self.directory / f".{key}.{os.getpid()}.tmp"
            tmp.write_text(json.dumps({"optimum": value}))
            os.replace(tmp, self.directory / f"{key}.json")
            self._prune()
        except OSError:
            pass  # a cache that cannot be written is no cache: the fit's result stands

    def _prune(self) -> None:
        assert self.directory is not None  # called after a write into it
        entries = list(self.directory.glob("*.json"))
        if len(entries) <= MAX_ENTRIES:
            return
        entries.sort(key=lambda p: p.stat().st_mtime)
        for p in entries[: len(entries) - MAX_ENTRIES]:
            p.unlink(missing_ok=True)

    # -------------------------------------------------------------- sources
    def add_source(self, path: str | os.PathLike) -> int:
        """Read entries from a JSON file written by :meth:`export`; returns how many (0 if unreadable)."""
        try:
            data = json.loads(Path(path).read_text())
            entries = {str(k): [float(x) for x in v] for k, v in data["entries"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return 0
        self._sources.update(entries)
        return len(entries)

    def export(self, path: str | os.PathLike) -> int:
        """Write every entry this cache looked up or stored (``seen``) as a source file; returns how many."""
        Path(path).write_text(json.dumps({"format": "beerpong-gp-fits", "version": VERSION, "entries": self.seen},
                                         indent=0, sort_keys=True))
        return len(self.seen)
