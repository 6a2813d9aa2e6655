"""The beerpong throw as a gymnasium environment (optional: ``pip install 'beerpong-core[gym]'``).

An episodic black-box task, as fancy_gym's BeerPong is: one step per episode.

- **action**: the 15 policy parameters (``Box`` within the simulator's
  parameter bounds; an action outside them is clipped, ``info["clipped"]``);
  with ``normalize_actions=True`` a ``Box(-1, 1, (15,))`` instead, mapped
  affinely onto the bounds (-1 the lower, 0 the midpoint, +1 the upper), as
  Stable-Baselines3's learners and its ``check_env`` expect.
- **observation**: the cup distance (m), shape (1,), drawn on ``reset``.
- **reward**: the paper's, ``exp(-10 delta)`` (0 with fewer than two bounces).
- **terminated** after the one step; ``info`` holds the rollout's fields
  (``Rollout.to_dict`` without the trajectory), its ``success`` and ``d2``;
  ``info["parameters"]`` are the parameters thrown (the bounds' units, after
  the mapping and the clipping).

The cup comes from a scenario, built as a :class:`~beerpong_core.spec.RunSpec`
names it (``self.run_spec``): by default the paper's shifting cup with a new
distance ~ U[2, 3.7] every episode (``scenario="shifting"``,
``scenario_settings={"every": 1, "draw_first": True}``), seeded by
``reset(seed=...)``; a fixed ``cup=`` gives the static scenario.  Another
scenario starts from ``cup=``, else from the simulator's default cup.

A normalised action outside [-1, 1] maps beyond the bounds and is clipped
there (``info["clipped"]``): the same throw as
``gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)`` over the plain
environment gives, since that wrapper maps affinely without clipping and the
environment clips at its bounds.  ``normalize_actions`` is the environment's
option, not the run spec's: it changes the agent's interface, not the
episodes (``self.run_spec`` is the same either way).

Registered as ``beerpong/BeerPong-v0`` when this module is imported; the
constructor's keywords pass through ``gymnasium.make`` and
``gymnasium.make_vec`` (``vectorization_mode`` ``"sync"`` or ``"async"``)::

    import gymnasium as gym
    import beerpong_core.envs  # registers beerpong/BeerPong-v0
    env = gym.make("beerpong/BeerPong-v0")
    env = gym.make("beerpong/BeerPong-v0", normalize_actions=True)  # actions in [-1, 1]
    envs = gym.make_vec("beerpong/BeerPong-v0", num_envs=4, vectorization_mode="async")

``render_mode="rgb_array"``: ``render()`` returns the side view of the last
throw (:func:`beerpong_core.plots.side_view`) as an (h, w, 3) uint8 array.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the message is the point
    raise ImportError("beerpong_core.envs needs gymnasium: pip install 'beerpong-core[gym]' (or pip install gymnasium)"
                      ) from exc

if TYPE_CHECKING:
    from .rollout import Rollout

__all__ = ["BeerpongEnv", "ENV_ID"]

ENV_ID = "beerpong/BeerPong-v0"


class BeerpongEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}
    action_space: spaces.Box
    observation_space: spaces.Box

    def __init__(self, simulator: str = "drake", scenario: str | None = None, cup: float | None = None,
                 scenario_settings: Mapping[str, Any] | None = None,
                 simulator_settings: Mapping[str, Any] | None = None, render_mode: str | None = None,
                 normalize_actions: bool = False) -> None:
        from .experiment import build_simulator, typed_settings
        from .spec import RunSpec
        from .task import task_of

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; "
                             f"use one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        if scenario is None:
            scenario, default_settings = (("static", {}) if cup is not None
                                          else ("shifting", {"every": 1, "draw_first": True}))
        else:
            default_settings = {}
        # the episodes' parts as a run spec has them (its learner is not used: the agent is the learner)
        spec = RunSpec(simulator=simulator, simulator_settings=dict(simulator_settings or {}), scenario=scenario,
                       scenario_settings={**default_settings, **dict(scenario_settings or {})}, cup=cup)
        self.run_spec = spec.replace(
            simulator_settings=typed_settings("simulators", simulator, spec.simulator_settings),
            scenario_settings=typed_settings("scenarios", scenario, spec.scenario_settings))
        self.simulator = build_simulator(simulator, self.run_spec.simulator_settings)
        self.task = task_of(self.simulator)
        self.scenario_name = scenario
        low, high = (np.asarray(b, dtype=np.float64) for b in self.simulator.parameter_bounds())  # (P,) each
        #: the simulator's parameter bounds, (P,) each: what a normalised action maps onto
        self.parameter_low, self.parameter_high = low, high
        self.normalize_actions = bool(normalize_actions)
        if self.normalize_actions:
            self.action_space = spaces.Box(low=-1.0, high=1.0, shape=low.shape, dtype=np.float64)
        else:
            self.action_space = spaces.Box(low=low, high=high, dtype=np.float64)
        c_low, c_high = self.task.cup_range
        self.observation_space = spaces.Box(low=np.array([c_low]), high=np.array([c_high]), dtype=np.float64)
        self._scenario = self._make_scenario(0)
        self._episode = 0
        self._cup_distance: float | None = None
        self.last_rollout_: Rollout | None = None

    def _make_scenario(self, seed: int):
        from .experiment import build_scenario

        cup = self.task.default_cup if self.run_spec.cup is None else self.run_spec.cup
        return build_scenario(self.run_spec.scenario, self.run_spec.scenario_settings, cup, self.task.cup_range, seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._scenario = self._make_scenario(seed)
            self._episode = 0
        self._cup_distance = float(self._scenario.cup_distance(self._episode))
        self._episode += 1
        self.last_rollout_ = None
        return self._observation(), {"cup": self._cup_distance}

    def _observation(self) -> np.ndarray:
        return np.array([self._cup_distance], dtype=np.float64)  # (1,)

    def step(self, action):
        if self._cup_distance is None:
            raise RuntimeError("call reset() before step()")
        if self.last_rollout_ is not None:
            raise RuntimeError("the episode has ended (one step per episode): call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(self.action_space.shape)  # (P,)
        clipped = np.clip(a, self.action_space.low, self.action_space.high)  # (P,)
        record = self.render_mode == "rgb_array"
        cup_position = self.simulator.cup_position(self._cup_distance)
        rollout = self.simulator.simulate(self.parameters_of(clipped), cup_position, record_trajectory=record)
        self.last_rollout_ = rollout
        info = rollout.to_dict()
        info.pop("ball_trajectory", None)
        info.update(success=bool(rollout.success), d2=rollout.d2, cup=self._cup_distance,
                    clipped=bool(np.any(clipped != a)))
        return self._observation(), float(rollout.reward), True, False, info

    def parameters_of(self, action: Any) -> np.ndarray:
        """(P,) the parameters an action within the action space throws: itself, or a normalised one mapped.

        The map is affine, ``low + (action + 1) / 2 * (high - low)``, written so that -1 and +1 give the bounds
        exactly.
        """
        a = np.asarray(action, dtype=np.float64).reshape(self.action_space.shape)  # (P,)
        if not self.normalize_actions:
            return a
        u = (a + 1.0) / 2.0  # (P,) 0 at the lower bound, 1 at the upper
        return (1.0 - u) * self.parameter_low + u * self.parameter_high

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from . import plots

        rollouts = [self.last_rollout_] if self.last_rollout_ is not None else []
        cup = self._cup_distance
        cups = [self.simulator.cup_position(cup)] if cup is not None else []
        fig = plots.side_view(rollouts, self.task, title=None if cup is None else f"cup {cup:g} m", cups=cups)
        return plots.to_rgb_array(fig)  # (h, w, 3) uint8


def _register() -> None:
    if ENV_ID not in gym.envs.registry:
        gym.register(id=ENV_ID, entry_point="beerpong_core.envs:BeerpongEnv")


_register()
