"""The three protocols a plugin implements: Simulator, Learner, Scenario.

They are :func:`typing.runtime_checkable` :class:`typing.Protocol` classes:
a plugin needs no base class, only these methods and attributes.
``isinstance(obj, Simulator)`` checks that the names exist; the conformance
checks in :mod:`beerpong_core.testing` check behaviour.

A simulator composes its own policy (the Drake simulator, the DMP of
:mod:`beerpong_core.dmp`) and tells learners the parameter layout in its
:class:`~beerpong_core.task.Task` (``parameter_names``).

Units everywhere: metres, seconds, radians, world frame with ``z`` up and
``y`` pointing from the robot to the cup.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .rollout import Rollout

__all__ = ["Simulator", "Learner", "Scenario"]


@runtime_checkable
class Simulator(Protocol):
    """Simulates one throw.

    Attributes
    ----------
    name:
        The registered name (``"drake"``).
    n_params:
        Length of the parameter vector it accepts.
    cup_range:
        ``(low, high)``: the cup distances (m, along ``y``) the scene supports.
    default_cup:
        The cup distance used when the user gives none.
    """

    name: str
    n_params: int
    cup_range: tuple[float, float]
    default_cup: float

    def cup_position(self, distance: float) -> np.ndarray:
        """The (3,) world position of the cup's bottom centre for a cup ``distance`` m from the robot."""
        ...

    def simulate(self, params: np.ndarray, cup_position: np.ndarray, *, record_trajectory: bool = False) -> Rollout:
        """Simulate one episode of ``params`` (n_params,) with the cup at ``cup_position`` (3,).

        Must be deterministic: equal inputs give an equal :class:`Rollout`.
        Must not raise for parameters a learner may propose: non-finite or
        mis-shaped parameters give a rollout with status
        ``"invalid_parameters"`` and reward 0.  ``record_trajectory`` adds the
        sampled ball trajectory (float32) to the rollout.  The reward lies in
        [0, 1] and the cup position is finite; the store refuses a rollout
        that breaks this, or has non-finite parameters with status ``"ok"``,
        and ends the run naming the simulator.  ``success`` should be the
        game's rule on a throw the robot can make as asked (the Drake
        simulator requires status ``"ok"`` and no torque beyond a limit).
        """
        ...

    def config(self) -> Mapping[str, Any]:
        """The JSON-serialisable configuration that determines the physics.

        Two simulators with equal configs give equal rollouts; the store keeps
        it and a stable hash of it with every run.  The registered factory
        should accept it back (``factory(**config())`` builds the same
        simulator), so that ``bp replay`` and ``bp plot --throws`` rebuild a
        stored run's simulator.
        """
        ...

    def initial_parameters(self, rng: np.random.Generator) -> np.ndarray:
        """A random (n_params,) starting point (the paper's section 3.1.1 initialisation)."""
        ...

    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Safe ``(low, high)`` bounds (n_params,) each, for learners that need a box."""
        ...

    # Optional: ``task() -> beerpong_core.task.Task``, the scene's facts for learners (cup geometry, table
    # extent, episode length, parameter names).  Without it, learners get a Task of the members above only.
    # Optional: ``animation_html(params, cup_position) -> (Rollout, str)``, the throw simulated and drawn as a
    # self-contained HTML page (bp replay --html; the Drake simulator's is a Meshcat recording).


@runtime_checkable
class Scenario(Protocol):
    """Decides where the cup stands for each rollout.

    ``cup_distance(k)`` is the cup distance (m) for rollout ``k`` (0-based,
    counted over the whole run), inside the simulator's ``cup_range``.  It
    must be a pure function of ``k`` and the scenario's own configuration
    (seeded), so a run can be replayed.  A batch is thrown at the cup of its
    first rollout (:mod:`beerpong_core.learning`).  The factory may declare
    ``options`` (name -> type): what ``--scenario-set key=value`` accepts.
    """

    name: str

    def cup_distance(self, k: int) -> float:
        ...

    def config(self) -> Mapping[str, Any]:
        """JSON-serialisable configuration, stored with the run."""
        ...


@runtime_checkable
class Learner(Protocol):
    """A policy-search algorithm with an ask/tell interface.

    Life cycle (:class:`beerpong_core.experiment.Experiment` runs it)::

        learner = LearnerClass(**hyperparameters)
        learner.setup(n_params, bounds, initial, seed, task=task)   # task= if setup accepts it
        learner.warm_start(stored_rollouts)      # only if it declares the "warm_start" capability
        while ...:
            batch = learner.ask(cup_position)    # (n_batch, n_params), all thrown at this cup
            rollouts = [simulate(p, cup) for p in batch]
            learner.tell(rollouts)               # same order as asked; may be a prefix of the batch

    Hyperparameters are the keyword arguments of ``__init__`` and must be
    declared in the class attribute ``hyperparameters`` (name -> type) so the
    CLI's ``--set`` can validate them; learned state lives in attributes
    ending in ``_`` (``theta_``, ``best_params_``), set by ``setup``.
    Optional class attributes: ``capabilities`` (``"warm_start"``,
    ``"model_file"``; :data:`beerpong_core.learner.CAPABILITIES`) and
    ``batch_size`` (rollouts per ``ask``, default 1).  Optional: a
    ``sources=`` keyword of ``warm_start`` (the stores' paths), and
    ``summary() -> str``, one line on how the learner used a warm start or a
    model file, which ``bp learn`` prints.
    :class:`beerpong_core.learner.BaseLearner` provides all of it.
    """

    name: str
    hyperparameters: Mapping[str, type]

    def setup(self, n_params: int, bounds: tuple[np.ndarray, np.ndarray], initial: np.ndarray, seed: int) -> None:
        """Reset the learned state; ``initial`` (n_params,) is the first mean/guess.

        A learner that accepts a ``task`` keyword gets the simulator's
        :class:`~beerpong_core.task.Task` (scene facts, parameter names).
        """
        ...

    def warm_start(self, rollouts: Sequence[Rollout]) -> None:
        """Take stored rollouts (any cup position, any learner) as prior experience."""
        ...

    def ask(self, cup_position: np.ndarray) -> np.ndarray:
        """Propose the next batch of parameters, (n_batch, n_params), for the cup at ``cup_position`` (3,)."""
        ...

    def tell(self, rollouts: Sequence[Rollout]) -> None:
        """Observe the rollouts of the last ``ask``, in the same order (a prefix when the run ended inside the
        batch)."""
        ...

    def get_params(self) -> dict[str, Any]:
        """The hyperparameters, as passed to ``__init__``."""
        ...

