"""Per-env sliding windows of (observation, action) pairs, as the policy sees them when acting."""

from typing import NamedTuple

import numpy as np


class HistoryState(NamedTuple):
    """
    The last ``history_length`` (observation, action) pairs of each env, oldest first.

    It is the ``state`` that :meth:`MultiViewPolicy.predict` takes and returns, like the LSTM states of
    ``RecurrentPPO``: ``(history_observations, history_actions, history_mask)``.

    :param observations: shape ``(n_envs, history_length, *obs_shape)``
    :param actions: scaled actions in [-1, 1], shape ``(n_envs, history_length, action_dim)``
    :param mask: 1.0 for a real step, 0.0 for padding, shape ``(n_envs, history_length)``
    """

    observations: np.ndarray
    actions: np.ndarray
    mask: np.ndarray


def empty_history(n_envs: int, history_length: int, obs_shape: tuple[int, ...], action_dim: int) -> HistoryState:
    """
    A window with only padding, as at the start of an episode.

    :param n_envs: number of envs
    :param history_length: number of past steps in a window
    :param obs_shape: shape of one observation
    :param action_dim: dimension of the action
    :return: the all-padding state
    """
    return HistoryState(
        np.zeros((n_envs, history_length, *obs_shape), dtype=np.float32),
        np.zeros((n_envs, history_length, action_dim), dtype=np.float32),
        np.zeros((n_envs, history_length), dtype=np.float32),
    )


def reset_history(state: HistoryState, episode_start: np.ndarray) -> HistoryState:
    """
    Return ``state`` with the windows cleared for the envs where ``episode_start`` is true (a copy if any is).

    :param state: the current windows
    :param episode_start: boolean array of shape ``(n_envs,)``
    :return: the new windows
    """
    if not np.any(episode_start):
        # The common case on every training step: nothing to clear, no copy
        return state
    keep = 1.0 - np.asarray(episode_start, dtype=np.float32).reshape(-1)
    return HistoryState(
        state.observations * keep.reshape(-1, *([1] * (state.observations.ndim - 1))),
        state.actions * keep[:, None, None],
        state.mask * keep[:, None],
    )


def push_history(state: HistoryState, observation: np.ndarray, action: np.ndarray) -> HistoryState:
    """
    Return the windows shifted by one step, with (observation, action) appended as the newest pair.

    :param state: the current windows
    :param observation: the observation each env acted on, shape ``(n_envs, *obs_shape)``
    :param action: the scaled action each env took, shape ``(n_envs, action_dim)``
    :return: the new windows
    """
    n_envs = state.mask.shape[0]
    observations = np.concatenate([state.observations[:, 1:], np.asarray(observation, np.float32)[:, None]], axis=1)
    actions = np.concatenate(
        [state.actions[:, 1:], np.asarray(action, np.float32).reshape(n_envs, 1, -1)],
        axis=1,
    )
    mask = np.concatenate([state.mask[:, 1:], np.ones((n_envs, 1), dtype=np.float32)], axis=1)
    return HistoryState(observations, actions, mask)
