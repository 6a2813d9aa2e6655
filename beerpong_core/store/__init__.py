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
file that :func:`open_store` reads (it opens with ``swmr=True``) with every
rollout whose ``append`` returned.  Plain HDF5 readers (``h5py.File(p, "r")``,
HDFView) refuse such a file until its consistency flags are cleared with
:func:`repair` (``bp store repair FILE``).

Modules: :mod:`~beerpong_core.store.layout` (schema version, the datasets of
a run, enum codes, JSON attributes, :func:`config_hash`),
:mod:`~beerpong_core.store.files` (checking and opening files),
:mod:`~beerpong_core.store.lock` (the writer lock),
:mod:`~beerpong_core.store.faults` (errors of damaged files and failed writes,
the write-failure state), :mod:`~beerpong_core.store.recovery` (:func:`repair`),
:mod:`~beerpong_core.store.writer` (:class:`RolloutStore`, :class:`RunWriter`)
and :mod:`~beerpong_core.store.reader` (:func:`open_store`,
:class:`StoreReader`, :class:`RunInfo`).  Every name of the former single
module is importable from ``beerpong_core.store`` itself; a test that replaces
a function replaces it where it is looked up (``beerpong_core.store.writer._publish``).
"""

from __future__ import annotations

# Every name the single-module store defined, private ones included (tests and tools import some).
from .faults import (
    _ABANDONED,
    _H5_ERRORS,
    _H5CLEAR_COMMAND,
    _REPAIR_COMMAND,
    _Corrupt,
    _damaged,
    _disk_error,
    _repair_fix,
    exit_after_write_failure,
    write_failed,
)
from .files import (
    _HDF5_SIGNATURE,
    _LOST_WRITE,
    _ROOM,
    _check_root,
    _check_store,
    _classify_open_error,
    _existing_file,
    _hdf5_end_of_allocation,
    _open_error,
    _open_for_append,
    _open_for_read,
    _opens_plainly,
    _remove_stale_creating_files,
    _require_complete,
    _require_hdf5,
    _require_room,
    _stopped_writing,
    _superblock,
    _superblock_flags,
)
from .layout import (
    _ADDED_COLUMNS,
    _BODY_CODE,
    _BODY_DTYPE,
    _CHUNK_ROWS,
    _CLOSED,
    _CLOSED_NORMALLY,
    _COLUMN,
    _COLUMNS,
    _ENDED_BY_ERROR,
    _ERROR,
    _FROZEN_BODIES,
    _FROZEN_STATUSES,
    _JSON_ATTRS,
    _LIBVER,
    _N_COMPLETE,
    _P,
    _ROLLOUT_COLUMNS,
    _RUN_PREFIX,
    _STATUS_CODE,
    _STATUS_DTYPE,
    _TABLE_ROWS,
    BODY_NAMES,
    FORMAT,
    SCHEMA_VERSION,
    STATUS_NAMES,
    _attr_str,
    _check_schema,
    _Column,
    _json_default,
    _run_id,
    _run_index,
    _to_json,
    config_hash,
)
from .lock import _WriterLock
from .reader import _CUP_TOLERANCE, CupSelector, RunInfo, RunSelector, StoreReader, open_store
from .recovery import _check_readable, _clear_status_flags, _hdf5_function, repair
from .writer import RolloutStore, RunWriter, _create_run_group, _publish, _validate_name

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "STATUS_NAMES",
    "BODY_NAMES",
    "RolloutStore",
    "RunWriter",
    "StoreReader",
    "RunInfo",
    "open_store",
    "repair",
    "config_hash",
]
