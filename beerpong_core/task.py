"""What a simulator tells a learner about its task: :class:`Task`.

A learner that needs scene facts (how high the cup's rim is, where the table
begins, how long an episode lasts, what each parameter means) reads them
from the :class:`Task` it is given in ``setup(..., task=task)`` instead of
copying one simulator's numbers, so it works unchanged on another simulator
plugin.  A simulator describes itself with ``task()``
(:class:`~beerpong_core.protocols.Simulator`); for a simulator without one,
:func:`task_of` builds the part every simulator knows (parameters, bounds,
cup range) and leaves the scene facts ``None``.

Conventions: metres and seconds, world frame with ``z`` up; the cup stands
on the line ``x = 0`` and its distance from the robot is its ``y``
(:attr:`Task.distance_axis`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .reward import CupGeometry

__all__ = ["Task", "task_of", "dmp_parameter_names"]


@dataclass(frozen=True)
class Task:
    """The task a simulator poses, as learners need it.

    Attributes
    ----------
    n_params:
        Length of the parameter vector.
    parameter_names:
        (n_params,) names, in vector order (for the DMP: ``goal.<joint>``, then
        ``w<i>.<joint>``); plots and model reports label axes with them.
    bounds:
        ``(low, high)``, (n_params,) each: the box a learner must stay in.
    cup_range, default_cup:
        The cup distances (m along ``y``) the scene supports, and the default.
    cup:
        The cup's inner geometry (radii at bottom and rim, height), or None.
    ball_radius:
        m, or None.
    table_y:
        ``(near, far)``: the table's extent along the distance axis (m), or None.
    table_height:
        Height of the table's surface (m), or None.
    episode_length:
        Seconds after which a rollout ends (the paper: 2 s); a ball not in the
        cup by then scores nothing.  None if the simulator does not say.
    distance_axis:
        Index of the world axis along which the cup distance is measured (1: ``y``).
    """

    n_params: int
    parameter_names: tuple[str, ...]
    bounds: tuple[np.ndarray, np.ndarray]
    cup_range: tuple[float, float]
    default_cup: float
    cup: CupGeometry | None = None
    ball_radius: float | None = None
    table_y: tuple[float, float] | None = None
    table_height: float | None = None
    episode_length: float | None = None
    distance_axis: int = 1
    extra: dict[str, Any] = field(default_factory=dict)  # simulator-specific facts, JSON-serialisable

    def __post_init__(self) -> None:
        if len(self.parameter_names) != self.n_params:
            raise ValueError(f"{len(self.parameter_names)} parameter names for {self.n_params} parameters")

    @property
    def rim_height(self) -> float | None:
        """Height of the cup's rim above the cup position (m), or None."""
        return None if self.cup is None else float(self.cup.height)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable copy (for run metadata and ``bp plugins --json``)."""
        return {
            "n_params": self.n_params, "parameter_names": list(self.parameter_names),
            "bounds": [np.asarray(b, dtype=float).tolist() for b in self.bounds],
            "cup_range": list(self.cup_range), "default_cup": self.default_cup,
            "cup": None if self.cup is None else {"bottom_radius": self.cup.bottom_radius,
                                                  "top_radius": self.cup.top_radius, "height": self.cup.height},
            "ball_radius": self.ball_radius, "table_y": None if self.table_y is None else list(self.table_y),
            "table_height": self.table_height, "episode_length": self.episode_length,
            "distance_axis": self.distance_axis, "extra": dict(self.extra),
        }


def dmp_parameter_names(joint_names: tuple[str, ...], n_basis: int) -> tuple[str, ...]:
    """``goal.<joint>`` for each joint, then ``w<i>.<joint>`` (the :mod:`beerpong_core.dmp` layout)."""
    return tuple([f"goal.{j}" for j in joint_names] + [f"w{i}.{j}" for j in joint_names for i in range(n_basis)])


def task_of(simulator: Any) -> Task:
    """The simulator's :class:`Task`: its own ``task()`` if it has one, else what every simulator tells."""
    own = getattr(simulator, "task", None)
    if callable(own):
        task = own()
        if not isinstance(task, Task):
            from .errors import PluginError

            raise PluginError(f"simulator {getattr(simulator, 'name', simulator)!r}: task() returned "
                              f"{type(task).__name__}, not a beerpong_core.task.Task",
                              "return beerpong_core.task.Task(...) from task(), or remove the method")
        return task
    n = int(simulator.n_params)
    low, high = (np.asarray(b, dtype=float) for b in simulator.parameter_bounds())
    cup_low, cup_high = (float(x) for x in simulator.cup_range)
    return Task(n_params=n, parameter_names=tuple(f"p{i}" for i in range(n)), bounds=(low, high),
                cup_range=(cup_low, cup_high), default_cup=float(simulator.default_cup))
