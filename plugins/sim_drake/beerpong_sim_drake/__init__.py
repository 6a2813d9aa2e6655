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


def _make(**config: Any):
    from .config import DrakeSimConfig
    from .simulator import DrakeWamSimulator

    # a stored run's simulator_config (DrakeWamSimulator.config()) builds the same simulator again
    return DrakeWamSimulator(DrakeSimConfig.from_dict(config)) if config else DrakeWamSimulator()


@hookimpl
def bp_register_simulators(register) -> None:
    register("drake", _make, description="Barrett WAM in Drake: arm tracks the DMP, ball bounces on the table")
