"""The built-in loggers, registered through the ``core_loggers`` entry point like any plugin's: ``mlflow`` and
``tensorboard``.  Their libraries are optional extras, imported only when a run logs to them."""

from __future__ import annotations

from ..hookspecs import Register, hookimpl
from ..plugins import Lazy


@hookimpl
def bp_register_loggers(register: Register) -> None:
    register("mlflow", Lazy("beerpong_core.loggers.mlflow_logger:MlflowLogger"),
             description="MLflow tracking (MLFLOW_TRACKING_URI, else ./mlflow.db); pip install 'beerpong-core[mlflow]'")
    register("tensorboard", Lazy("beerpong_core.loggers.tensorboard_logger:TensorBoardLogger"),
             description="TensorBoard event files (bp-runs/tensorboard); pip install 'beerpong-core[tensorboard]'")
