"""A replay buffer that stores each transition once and rebuilds history windows at sample time."""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


class MultiViewReplayBufferSamples(NamedTuple):
    """
    A batch of transitions with their history windows (oldest step first).

    ``history_*`` is the window that ends at step t-1 (what the policy saw when acting at step t),
    ``next_history_*`` the window that ends at step t (what it sees at step t+1). Masks are 1.0 for a real
    step and 0.0 for padding; padded entries are zeros.
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    history_observations: th.Tensor
    history_actions: th.Tensor
    history_mask: th.Tensor
    next_history_observations: th.Tensor
    next_history_actions: th.Tensor
    next_history_mask: th.Tensor
    # Kept for compatibility with code written for SB3's ``ReplayBufferSamples`` (n-step returns are not used)
    discounts: th.Tensor | None = None


class MultiViewReplayBuffer(ReplayBuffer):
    """
    Replay buffer for history-based policies.

    Each transition is stored once, exactly as in SB3's ``ReplayBuffer``, together with one integer: how
    many steps of its episode came before it. A history window is rebuilt at sample time by indexing back
    in the same env column; steps of an earlier episode and slots that the circular buffer has already
    overwritten are masked. Memory per transition therefore does not grow with ``history_length``.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (must be False): with a single observation array the
        terminal observation of an episode would be overwritten by the first one of the next.
    :param handle_timeout_termination: Handle timeout termination (due to timelimit) separately and treat
        the task as infinite horizon task (truncated transitions bootstrap). Windows end at the episode
        boundary either way.
    :param history_length: Number of past (observation, action) pairs in a window
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        history_length: int = 15,
    ):
        if optimize_memory_usage:
            raise ValueError(
                "MultiViewReplayBuffer does not support optimize_memory_usage=True: the terminal observation of an "
                "episode would be overwritten by the first observation of the next one. Pass optimize_memory_usage=False "
                "(the buffer already stores each transition once, whatever the history length)."
            )
        if history_length < 1:
            raise ValueError(f"history_length must be at least 1, got {history_length}.")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.history_length = history_length
        # Steps of the same episode before each stored transition: enough to rebuild every window
        self.episode_steps = np.zeros((self.buffer_size, self.n_envs), dtype=np.int32)
        self._current_episode_steps = np.zeros(self.n_envs, dtype=np.int32)

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "_current_episode_steps"):
            self._current_episode_steps[:] = 0

    def start_new_episodes(self) -> None:
        """Mark the next transition of every env as the first of its episode (call it after resetting the envs)."""
        self._current_episode_steps[:] = 0

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self.episode_steps[self.pos] = self._current_episode_steps
        super().add(obs, next_obs, action, reward, done, infos)
        # ``done`` covers terminations and truncations: the next step of that env starts a new episode
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        self._current_episode_steps = np.where(done, 0, self._current_episode_steps + 1).astype(np.int32)

    def window_indices(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Buffer slots and validity of the steps t-n, ..., t for the transitions at ``batch_inds``.

        :param batch_inds: slots of the transitions (step t), shape (batch,)
        :param env_indices: env column of each transition, shape (batch,)
        :return: ``slots`` of shape (batch, n + 1), oldest first and the transition itself last, and
            ``valid`` (bool, same shape): the step belongs to the same episode and is still stored.
        """
        offsets = np.arange(-self.history_length, 1)
        slots = (batch_inds[:, None] + offsets[None, :]) % self.buffer_size
        # Slots older than t that still hold data: back to ``pos`` (the oldest) when full, back to 0 otherwise
        stored = (batch_inds - self.pos) % self.buffer_size if self.full else batch_inds
        steps_back = np.minimum(self.episode_steps[batch_inds, env_indices], stored)
        valid = -offsets[None, :] <= steps_back[:, None]
        return slots, valid

    def get_samples(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> MultiViewReplayBufferSamples:
        """
        The transitions at (``batch_inds``, ``env_indices``) with their history windows.

        :param batch_inds: buffer slots, shape (batch,)
        :param env_indices: env columns, shape (batch,)
        :param env: VecNormalize wrapper whose statistics normalize observations and rewards, if any
        :return: the samples, as float32 tensors on the buffer's device
        """
        slots, valid = self.window_indices(batch_inds, env_indices)
        mask = valid.astype(np.float32)
        columns = env_indices[:, None]
        # Normalise before masking so that padding stays exactly zero
        obs_window = self._normalize_obs(self.observations[slots, columns], env).astype(np.float32)
        obs_window *= mask.reshape(*mask.shape, *([1] * (obs_window.ndim - 2)))
        action_window = self.actions[slots, columns].astype(np.float32) * mask[..., None]
        n = self.history_length
        data = (
            obs_window[:, n],
            action_window[:, n],
            self._normalize_obs(self.next_observations[batch_inds, env_indices], env).astype(np.float32),
            # Only use dones that are not due to timeouts (timeouts stay zero unless handle_timeout_termination)
            (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env).astype(np.float32),
            obs_window[:, :n],
            action_window[:, :n],
            mask[:, :n],
            obs_window[:, 1:],
            action_window[:, 1:],
            mask[:, 1:],
        )
        return MultiViewReplayBufferSamples(*(self.to_torch(np.ascontiguousarray(array)) for array in data))

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> MultiViewReplayBufferSamples:  # type: ignore[override]
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self.get_samples(batch_inds, env_indices, env)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> MultiViewReplayBufferSamples:  # type: ignore[override]
        """
        Sample a batch of transitions uniformly, with their history windows.

        :param batch_size: number of transitions
        :param env: VecNormalize wrapper to normalize observations and rewards, if any
        :return: the samples
        """
        upper_bound = self.buffer_size if self.full else self.pos
        batch_inds = np.random.randint(0, upper_bound, size=batch_size)
        return self._get_samples(batch_inds, env=env)
