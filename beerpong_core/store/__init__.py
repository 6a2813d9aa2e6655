"""The HDF5 rollout store: every rollout of every run, crash-safe and self-describing.

One file holds one or more *runs* (``/runs/run-0000``, ``/runs/run-0001``, ...).
A run is one learner working on one scenario with one simulator; its
metadata are attributes of the run group, its rollouts rows of resizable
datasets appended one at a time.  The layout is specified, item by item, in
``docs/store-format.md`` (schema version :data:`SCHEMA_VERSION`).

Writing::

    with RolloutStore.create_run("runs.h5", learner="pi2", learner_params={...},
                                 scenario="fixed-cup", scenario_config={...},
                                 simulator="drake", simulator_config={...},
                                 seed=1) as run:
        run.append(rollout, iteration=0, sample=3)

Reading::

    with open_store("runs.h5") as store:
        for info in store.runs():
            print(info.run_id, info.n_rollouts)
        rollouts = store.rollouts(learner="pi2", cup=2.1)

Crash safety.  The writer creates the file and all datasets of the run,
flushes, and switches to HDF5 SWMR (single writer, multiple readers) mode
before the first rollout.  Each :meth:`RunWriter.append` writes the row,
flushes, then writes the run's ``n_complete`` counter and flushes again;
readers read only ``n_complete`` rows.  A writer killed with SIGKILL leaves a
file that :func:`open_store` reads with every rollout whose ``append``
returned.  Plain HDF5 readers (``h5py.File(p, "r")``, HDFView) refuse such a
file until its consistency flags are cleared with :func:`repair` (``bp store
repair FILE``).

Damaged and hostile files.  :func:`open_store` opens in SWMR mode only while
a writer holds the file (its metadata read attempts capped: a bad checksum is
an error, not a hang), checks every run against the layout before anything
is read, and checks the values the writer checks as they are read; every
dataset carries Fletcher-32 checksums.  Each failure is one
:class:`~beerpong_core.errors.StoreError` naming the run and the dataset.

Modules: :mod:`~beerpong_core.store.layout` (schema version, the columns of
a run made from the fields of :class:`~beerpong_core.rollout.Rollout`, enum
codes, filters, JSON attributes, :func:`config_hash`),
:mod:`~beerpong_core.store.schema` (a run checked against the layout),
:mod:`~beerpong_core.store.files` (checking and opening files),
:mod:`~beerpong_core.store.hdf5` (HDF5 calls h5py does not wrap),
:mod:`~beerpong_core.store.lock` (the writer lock),
:mod:`~beerpong_core.store.faults` (errors of damaged files and failed writes,
the write-failure state), :mod:`~beerpong_core.store.recovery` (:func:`repair`),
:mod:`~beerpong_core.store.writer` (:class:`RolloutStore`, :class:`RunWriter`),
:mod:`~beerpong_core.store.reader` (:func:`open_store`, :class:`StoreReader`,
:class:`RunInfo`) and :mod:`~beerpong_core.store.export` (the store as one
table, CSV).  The names below are the store's API; everything else is
imported from the module that defines it.
"""

from __future__ import annotations

from .faults import exit_after_write_failure, write_failed
from .layout import BODY_NAMES, COLUMNS, FORMAT, SCHEMA_VERSION, STATUS_NAMES, Column, config_hash
from .reader import CupSelector, RunInfo, RunSelector, StoreReader, cup_mask, open_store
from .recovery import repair
from .writer import RolloutStore, RunWriter

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "STATUS_NAMES",
    "BODY_NAMES",
    "COLUMNS",
    "Column",
    "RolloutStore",
    "RunWriter",
    "StoreReader",
    "RunInfo",
    "RunSelector",
    "CupSelector",
    "cup_mask",
    "open_store",
    "repair",
    "config_hash",
    "write_failed",
    "exit_after_write_failure",
]
