"""The Drake simulator of the Barrett WAM beerpong scene, a beerpong plugin.

Registered through the ``beerpong`` entry-point group (see this
distribution's ``pyproject.toml``) exactly as a third-party plugin would be.
Importing this package does not import Drake; the simulator class does.
"""

from __future__ import annotations

from typing import Any

from beerpong_core.hookspecs import hookimpl

__all__ = ["DrakeWamSimulator", "bp_register_simulators"]


def __getattr__(name: str) -> Any:
    if name == "DrakeWamSimulator":
        from .simulator import DrakeWamSimulator

        return DrakeWamSimulator
    raise AttributeError(name)


class _Factory:
    """Builds the Drake simulator from settings: any fields of ``DrakeSimConfig`` (``bp learn --sim-set``), or a
    stored run's whole ``simulator_config`` (which builds the same simulator again).

    ``options`` (name -> type) and ``defaults`` are the configuration's fields, read on first use (the
    configuration module imports numpy, which ``bp --help`` does not).
    """

    def __call__(self, **config: Any):
        from .config import DrakeSimConfig
        from .simulator import DrakeWamSimulator

        return DrakeWamSimulator(DrakeSimConfig.from_dict(config)) if config else DrakeWamSimulator()

    @property
    def options(self) -> dict[str, Any]:
        import dataclasses
        import typing

        from .config import DrakeSimConfig

        hints = typing.get_type_hints(DrakeSimConfig)
        return {f.name: hints[f.name] for f in dataclasses.fields(DrakeSimConfig)}

    @property
    def defaults(self) -> dict[str, Any]:
        from .config import DrakeSimConfig

        return DrakeSimConfig().to_dict()


@hookimpl
def bp_register_simulators(register) -> None:
    register("drake", _Factory(), description="Barrett WAM in Drake: arm tracks the DMP, ball bounces on the table")
