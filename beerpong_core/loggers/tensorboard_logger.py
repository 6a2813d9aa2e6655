"""The ``tensorboard`` logger: TensorBoard event files, written with the ``tensorboard`` package alone (no
TensorFlow, no torch).

``--log tensorboard`` writes under ``bp-runs/tensorboard``, ``--log tensorboard=DIR`` under ``DIR``; ``tensorboard
--logdir DIR`` shows the runs.  Each run is a directory of its own (a bench's trial one inside the bench's):

* metrics: scalars, one event per step;
* params: the HParams dashboard's session (``_hparams_/session_start_info``; its end and status at
  :meth:`TensorBoardRun.end`) and a ``params`` text, a table;
* texts: the text dashboard (``summary.json``, ``command``, ...);
* artifacts: a PNG as an image (``artifacts/NAME``); any other file's path as a text (``artifacts/NAME``): an
  event file holds no files.

Needs the ``tensorboard`` distribution (``pip install 'beerpong-core[tensorboard]'``).
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["TensorBoardLogger", "TensorBoardRun", "DEFAULT_LOGDIR"]

#: Where runs go without ``--log tensorboard=DIR``.
DEFAULT_LOGDIR = Path("bp-runs") / "tensorboard"

_INSTALL = "pip install 'beerpong-core[tensorboard]'"
_FLUSH_SECONDS = 2  # events reach the file at most this late


def _protos() -> Any:
    """The modules writing needs: ``(EventFileWriter, summary_pb2, event_pb2, tensor_pb2, ...)``."""
    try:
        from tensorboard.compat.proto import event_pb2, summary_pb2, tensor_pb2, tensor_shape_pb2, types_pb2
        from tensorboard.plugins.hparams import api_pb2, metadata, plugin_data_pb2
        from tensorboard.summary.writer.event_file_writer import EventFileWriter
    except ImportError as exc:
        raise ConfigError(f"--log tensorboard needs TensorBoard, which does not import here ({exc})",
                          _INSTALL) from None
    return EventFileWriter, summary_pb2, event_pb2, tensor_pb2, tensor_shape_pb2, types_pb2, api_pb2, metadata, \
        plugin_data_pb2


def _dir_name(name: str) -> str:
    """``name`` as one directory name (``osp/3`` -> ``osp-3``)."""
    return re.sub(r"[^A-Za-z0-9._=+-]+", "-", name).strip("-.") or "run"


class TensorBoardLogger:
    """Writes each run as event files in a directory of ``target`` (see the module docstring)."""

    name = "tensorboard"
    target_help = f"--log tensorboard=DIR: the log directory (default: {DEFAULT_LOGDIR})"
    requires = {"tensorboard": _INSTALL}

    def __init__(self, target: str | None = None) -> None:
        self.protos = _protos()
        self.logdir = Path(target).expanduser() if target is not None else DEFAULT_LOGDIR
        given = "--log tensorboard" + ("" if target is None else f"={target}")
        if self.logdir.exists() and not self.logdir.is_dir():
            raise ConfigError(f"{given}: {self.logdir} is a file, not a directory", "give a directory for the runs")
        try:
            self.logdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{given}: cannot make the directory {self.logdir}: {exc.strerror or exc}",
                              "give a directory you can write to") from None

    def start_run(self, name: str, params: Mapping[str, Any], *,
                  parent: TensorBoardRun | None = None) -> TensorBoardRun:
        base = self.logdir if parent is None else parent.directory
        directory = base / _dir_name(name)
        n = 1
        while directory.exists():  # a name used before: the same command again
            n += 1
            directory = base / f"{_dir_name(name)}-{n}"
        run = TensorBoardRun(self, directory)
        run.start(dict(params))
        return run


class TensorBoardRun:
    """One run's event file (``directory``)."""

    def __init__(self, logger: TensorBoardLogger, directory: Path) -> None:
        (self.EventFileWriter, self.summary_pb2, self.event_pb2, self.tensor_pb2, self.tensor_shape_pb2,
         self.types_pb2, self.api_pb2, self.hparams_metadata, self.plugin_data_pb2) = logger.protos
        self.logger = logger
        self.directory = directory
        directory.mkdir(parents=True)
        self.writer = self.EventFileWriter(str(directory), flush_secs=_FLUSH_SECONDS)

    @property
    def where(self) -> str:
        return f"{self.directory}; see it with: tensorboard --logdir {self.logger.logdir}"

    # ------------------------------------------------------------------ writing
    def _write(self, value: Any, step: int = 0) -> None:
        summary = self.summary_pb2.Summary(value=[value])
        self.writer.add_event(self.event_pb2.Event(wall_time=time.time(), step=int(step), summary=summary))

    def _hparams(self, tag: str, data: Any) -> None:
        """An HParams plugin record (``_hparams_/session_start_info``, ``..._end_info``)."""
        meta = self.hparams_metadata.create_summary_metadata(data)
        null = self.tensor_pb2.TensorProto(dtype=self.types_pb2.DT_FLOAT, tensor_shape=self.tensor_shape_pb2.
                                           TensorShapeProto(), float_val=[0.0])
        self._write(self.summary_pb2.Summary.Value(tag=tag, metadata=meta, tensor=null))

    def start(self, params: Mapping[str, Any]) -> None:
        start = self.plugin_data_pb2.SessionStartInfo(start_time_secs=time.time())
        for key, value in params.items():
            if isinstance(value, bool):
                start.hparams[key].bool_value = value
            elif isinstance(value, (int, float)):
                start.hparams[key].number_value = float(value)
            else:
                start.hparams[key].string_value = str(value)
        self._hparams(self.hparams_metadata.SESSION_START_INFO_TAG,
                      self.plugin_data_pb2.HParamsPluginData(session_start_info=start))
        rows = "\n".join(f"| {k} | {_cell(v)} |" for k, v in params.items())
        self.log_text("params", f"| param | value |\n| --- | --- |\n{rows}")

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        values = [self.summary_pb2.Summary.Value(tag=str(k), simple_value=float(v)) for k, v in metrics.items()]
        self.writer.add_event(self.event_pb2.Event(wall_time=time.time(), step=int(step),
                                                   summary=self.summary_pb2.Summary(value=values)))

    def log_text(self, key: str, text: str) -> None:
        meta = self.summary_pb2.SummaryMetadata(plugin_data=self.summary_pb2.SummaryMetadata.PluginData(
            plugin_name="text"))
        shape = self.tensor_shape_pb2.TensorShapeProto(dim=[self.tensor_shape_pb2.TensorShapeProto.Dim(size=1)])
        tensor = self.tensor_pb2.TensorProto(dtype=self.types_pb2.DT_STRING, tensor_shape=shape,
                                             string_val=[text.encode("utf-8")])
        self._write(self.summary_pb2.Summary.Value(tag=key, metadata=meta, tensor=tensor))

    def log_artifact(self, path: str) -> None:
        file = Path(path)
        if file.suffix.lower() == ".png":
            data = file.read_bytes()
            # the IHDR chunk: width, height, bit depth, colour type (0 grey, 2 RGB, 4 grey + alpha, 6 RGBA)
            width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
            channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(data[25] if len(data) > 25 else 6, 4)
            image = self.summary_pb2.Summary.Image(height=height, width=width, colorspace=channels,
                                                   encoded_image_string=data)
            self._write(self.summary_pb2.Summary.Value(tag=f"artifacts/{file.name}", image=image))
        else:
            self.log_text(f"artifacts/{file.name}", str(file.resolve()))

    def end(self, status: str) -> None:
        code = self.api_pb2.Status.STATUS_SUCCESS if status == "finished" else self.api_pb2.Status.STATUS_FAILURE
        try:
            self.log_text("status", status)
            end = self.plugin_data_pb2.SessionEndInfo(status=code, end_time_secs=time.time())
            self._hparams(self.hparams_metadata.SESSION_END_INFO_TAG,
                          self.plugin_data_pb2.HParamsPluginData(session_end_info=end))
        finally:
            self.writer.close()


def _cell(value: Any) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")
