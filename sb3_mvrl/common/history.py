"""Per-env sliding windows of (observation, action) pairs, as the policy sees them when acting."""

from collections.abc import Sequence
from typing import Any, NamedTuple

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


def check_episode_start(episode_start: Any, n_envs: int) -> np.ndarray:
    """
    The one rule for ``episode_start``, in training, ``predict`` and the exported runner: one boolean per env, given as
    bools or as numbers that are exactly 0 or 1.

    :param episode_start: the value passed
    :param n_envs: number of envs
    :return: ``(n_envs,)`` booleans
    :raises ValueError: naming what to pass, for another length, a string, or a number other than 0 and 1
    """
    starts = np.asarray(episode_start)
    if starts.size != n_envs:
        raise ValueError(
            f"episode_start must have one entry per env, shape ({n_envs},), got shape {starts.shape}: pass the dones of "
            "the previous step (all True at the start)."
        )
    numeric = np.issubdtype(starts.dtype, np.number) and np.isin(starts, (0, 1)).all()
    if starts.dtype != np.bool_ and not numeric:
        raise ValueError(
            f"episode_start must be booleans (or numbers that are exactly 0 or 1), got {starts.reshape(-1).tolist()!r}: "
            "pass the dones of the previous step, e.g. np.array([True, False])."
        )
    return starts.reshape(n_envs).astype(bool)


def non_finite_message(values: np.ndarray, what: str = "observation", envs: Sequence[int] | None = None) -> str | None:
    """
    :param values: ``(n, ...)`` values, one row per env
    :param what: what they are, for the message
    :param envs: the env index of each row (default: 0 to n-1)
    :return: None when every value is finite, else which envs hold a NaN or an infinity and in which dimensions
    """
    finite = np.isfinite(values)
    if finite.all():
        return None
    rows = ~finite.reshape(finite.shape[0], -1)
    envs = range(len(rows)) if envs is None else envs
    parts = [f"env {envs[row]}, dimensions {np.flatnonzero(rows[row]).tolist()}" for row in np.flatnonzero(rows.any(axis=1))]
    return f"non-finite {what} (NaN or infinity) in {'; '.join(parts)}"


def reset_history(state: HistoryState, episode_start: np.ndarray) -> HistoryState:
    """
    Return ``state`` with the windows cleared for the envs where ``episode_start`` is true (a copy if any is).

    A cleared window is set to its empty state, whatever it held (a NaN included).

    :param state: the current windows
    :param episode_start: boolean array of shape ``(n_envs,)`` (see :func:`check_episode_start`)
    :return: the new windows
    """
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if not starts.any():
        # The common case on every training step: nothing to clear, no copy
        return state
    cleared = HistoryState(*(array.copy() for array in state))
    for array in cleared:
        array[starts] = 0.0
    return cleared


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
