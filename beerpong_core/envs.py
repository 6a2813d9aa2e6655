"""The beerpong throw as a gymnasium environment (optional: ``pip install 'beerpong-core[gym]'``).

An episodic black-box task, as fancy_gym's BeerPong is: one step per episode.

- **action**: the 15 policy parameters (``Box`` within the simulator's
  parameter bounds; an action outside them is clipped, ``info["clipped"]``).
- **observation**: the cup distance (m), shape (1,), drawn on ``reset``.
- **reward**: the paper's, ``exp(-10 delta)`` (0 with fewer than two bounces).
- **terminated** after the one step; ``info`` holds the rollout's fields
  (``Rollout.to_dict`` without the trajectory), its ``success`` and ``d2``.

The cup comes from a scenario: by default the paper's shifting cup with a new
distance ~ U[2, 3.7] every episode (``scenario="shifting"``,
``scenario_settings={"every": 1}``), seeded by ``reset(seed=...)``; a fixed
``cup=`` gives the static scenario.  Other scenarios get ``cup=None`` unless
``cup=`` is given (a scenario draws its own first cup).  For learners that
want actions in [-1, 1], wrap it: ``gymnasium.wrappers.RescaleAction(env,
-1.0, 1.0)``.  Registered as ``beerpong/BeerPong-v0``
when this module is imported::

    import gymnasium as gym
    import beerpong_core.envs  # registers beerpong/BeerPong-v0
    env = gym.make("beerpong/BeerPong-v0")

``render_mode="rgb_array"``: ``render()`` returns the side view of the last
throw (:func:`beerpong_core.plots.side_view`) as an (h, w, 3) uint8 array.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the message is the point
    raise ImportError("beerpong_core.envs needs gymnasium: pip install 'beerpong-core[gym]' (or pip install gymnasium)"
                      ) from exc

__all__ = ["BeerpongEnv", "ENV_ID"]

ENV_ID = "beerpong/BeerPong-v0"


class BeerpongEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, simulator: str = "drake", scenario: str | None = None, cup: float | None = None,
                 scenario_settings: Mapping[str, Any] | None = None, simulator_options: Mapping[str, Any] | None = None,
                 render_mode: str | None = None) -> None:
        from .experiment import _check_settings, scenario_options_of
        from .plugins import call_factory, get_registry
        from .task import task_of

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; use one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        registry = get_registry()
        self.simulator = call_factory(registry.get("simulators", simulator), simulator_options,
                                      given_as="simulator_options")
        self.task = task_of(self.simulator)
        if scenario is None:
            scenario, default_settings = ("static", {}) if cup is not None else ("shifting", {"every": 1})
        else:
            default_settings = {}
        self._scenario_entry = registry.get("scenarios", scenario)
        settings = {**default_settings, **dict(scenario_settings or {})}
        declared = scenario_options_of(self._scenario_entry.factory)
        self._scenario_settings = _check_settings(settings, declared, f"scenario {scenario!r}", "option",
                                                  "scenario_settings")
        self._cup = cup
        self.scenario_name = scenario
        low, high = (np.asarray(b, dtype=np.float64) for b in self.simulator.parameter_bounds())  # (P,) each
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float64)
        c_low, c_high = self.task.cup_range
        self.observation_space = spaces.Box(low=np.array([c_low]), high=np.array([c_high]), dtype=np.float64)
        self._scenario = self._make_scenario(0)
        self._episode = 0
        self._cup_distance: float | None = None
        self.last_rollout_ = None

    def _make_scenario(self, seed: int):
        # without cup= a scenario draws its own cups, the first one included (the static one keeps the default)
        cup = self._cup if self._cup is not None else (self.task.default_cup if self.scenario_name == "static" else None)
        from .plugins import call_factory

        return call_factory(self._scenario_entry, self._scenario_settings, given_as="scenario_settings", cup=cup,
                            cup_range=self.task.cup_range, seed=int(seed))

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
        clipped = np.clip(a, self.action_space.low, self.action_space.high)
        record = self.render_mode == "rgb_array"
        rollout = self.simulator.simulate(clipped, self.simulator.cup_position(self._cup_distance),
                                          record_trajectory=record)
        self.last_rollout_ = rollout
        info = rollout.to_dict()
        info.pop("ball_trajectory", None)
        info.update(success=bool(rollout.success), d2=rollout.d2, cup=self._cup_distance,
                    clipped=bool(np.any(clipped != a)))
        return self._observation(), float(rollout.reward), True, False, info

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
