"""Running a stored run again from its spec, and saying whether it gave the same rollouts.

::

    from beerpong_core.rerun import rerun

    for r in rerun("bp-runs/osp.h5", out="bp-runs/again.h5"):
        print(r.source, r.comparison.verdict())

Every run ``bp learn`` (or a bench, or :func:`beerpong_core.experiment.run`)
stores carries its :class:`~beerpong_core.spec.RunSpec`; a run recorded
before runs carried one gets the spec its metadata describe
(:meth:`RunSpec.of_run`).  :func:`rerun` runs that spec into a new store and
compares the new rollouts with the stored ones
(:func:`beerpong_core.comparison.compare_many`): on the machine that recorded
the run they are the same bit for bit, serial or with workers; on another
machine the last bits of a float can differ, and the comparison gives the
largest difference per field and every changed outcome.  A stored run that
ended before its budget (stopped, killed) is rerun for as many rollouts as it
stored.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .comparison import DEFAULT_TOLERANCE, Comparison, compare_many
from .errors import ConfigError
from .spec import RunSpec

__all__ = ["Rerun", "rerun"]


@dataclass
class Rerun:
    """One stored run and its rerun."""

    source: str  # "STORE:run-0002"
    spec: RunSpec  # what was run again
    spec_stored: bool  # False: reconstructed from the metadata of a run recorded before specs were stored
    out: str
    run_id: str
    n_stored: int
    shortened: bool  # the stored run ended before its budget: rerun for its n_stored rollouts
    simulator_note: str | None  # set when the simulator's configuration hash is not the stored run's
    comparison: Comparison
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "spec": self.spec.to_dict(), "spec_stored": self.spec_stored,
                "out": self.out, "run": self.run_id, "stored_rollouts": self.n_stored, "shortened": self.shortened,
                "simulator_note": self.simulator_note, "seconds": round(self.seconds, 3),
                **self.comparison.to_dict()}


def rerun(path: str | os.PathLike, run: str | None = None, *, out: str | os.PathLike,
          tolerance: float = DEFAULT_TOLERANCE, workers: int | None = None,
          on_rollout: Callable[[int, Any], None] | None = None,
          on_start: Callable[[str, RunSpec, int], None] | None = None) -> list[Rerun]:
    """Rerun run ``run`` of the store at ``path`` (every run when None) into a new run of ``out`` each.

    ``workers`` replaces the spec's (the rollouts are the same); ``on_start(source, spec, n_rollouts)`` is called
    before each run, ``on_rollout(k, rollout)`` for every rollout.
    """
    from .experiment import Experiment
    from .store import config_hash, open_store
    from .stored import run_id as named_run

    path, out = Path(path), Path(out)
    if out.resolve() == path.resolve():
        raise ConfigError("--out names the store being rerun", "give the rerun a new file (--out NEW.h5)")
    with open_store(path) as store:
        wanted = named_run(store, str(path), run)
        runs = [info for info in store.runs() if wanted in (None, info.run_id)]
        stored = {info.run_id: store.rollouts(run=info.run_id) for info in runs}
    if not runs:
        raise ConfigError(f"{str(path)!r} holds no runs", "record one first (bp learn --out FILE)")
    results = []
    for info in runs:
        rollouts = stored[info.run_id]
        if not rollouts:
            raise ConfigError(f"{info.run_id} of {str(path)!r} holds no rollouts: there is nothing to compare",
                              "rerun another run (bp store info lists them)")
        spec, spec_stored = RunSpec.of_run(info.metadata, len(rollouts))
        if workers is not None:
            spec = spec.replace(workers=workers)
        exp = Experiment(spec).build()
        shortened = len(rollouts) < exp.total_rollouts()
        if shortened:
            exp = Experiment(spec.replace(rollouts=len(rollouts))).build()
        source = f"{path}:{info.run_id}"
        note = None
        recorded = info.metadata.get("simulator_config_hash")
        if recorded and recorded != config_hash(exp.simulator_.config()):
            note = (f"the simulator's configuration hashes {config_hash(exp.simulator_.config())}, the stored run's "
                    f"{recorded}: its defaults changed since, and the rollouts may differ for that reason")
        if on_start is not None:
            on_start(source, exp.spec, exp.total_rollouts())
        result = exp.run(out=out, on_rollout=on_rollout)
        if result.interrupted:
            raise KeyboardInterrupt
        labels = [f"{info.run_id} row {k}" for k in range(len(rollouts))]
        comparison = compare_many(rollouts, result.rollouts, tolerance, labels=labels)
        results.append(Rerun(source, exp.spec, spec_stored, str(out), str(result.run_id), len(rollouts), shortened,
                             note, comparison, result.seconds))
    return results
