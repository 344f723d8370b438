"""Small environments whose observations say which episode and step they come from."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces


class CountingEnv(gym.Env):
    """
    Observation ``[episode_id, step, noise]``: episode ids are unique across all instances, so a window entry
    can be traced back to the episode and step it came from. Episodes terminate at random (probability
    ``p_terminate`` per step); ``max_steps`` truncates them.
    """

    next_episode_id = 0

    def __init__(self, p_terminate: float = 0.1, max_steps: int = 12):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
        self.p_terminate = p_terminate
        self.max_steps = max_steps

    def _obs(self) -> np.ndarray:
        return np.array([self.episode_id, self.t, self.np_random.normal()], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        CountingEnv.next_episode_id += 1
        self.episode_id, self.t = CountingEnv.next_episode_id, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        terminated = bool(self.np_random.random() < self.p_terminate)
        truncated = self.t >= self.max_steps and not terminated
        return self._obs(), float(np.sum(action)), terminated, truncated, {}


@pytest.fixture
def counting_env_fn():
    return CountingEnv
