"""A replay buffer that stores each transition once and rebuilds history windows at sample time."""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl.common.checks import (
    check_cluster_sample_ratio,
    check_history_length,
    check_optimize_memory_usage,
    check_positive_int,
)

# Cluster labels: -1 (unlabelled) or a cluster index, so at most MAX_CLUSTERS clusters
LABEL_DTYPE = np.int16
MAX_CLUSTERS = int(np.iinfo(LABEL_DTYPE).max) + 1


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
    # With n-step returns (``n_steps > 1``, else None): per transition, the discount of the bootstrap value
    # (gamma ** steps taken), the discounted rewards of those steps, and the samples of the segment's last transition,
    # whose next observation, next window and done the target reads
    discounts: th.Tensor | None = None
    returns: th.Tensor | None = None
    last: "MultiViewReplayBufferSamples | None" = None


class MultiViewReplayBuffer(ReplayBuffer):
    """
    Replay buffer for history-based policies.

    Each transition is stored once, exactly as in SB3's ``ReplayBuffer``, together with one integer: how
    many steps of its episode came before it. A history window is rebuilt at sample time by indexing back
    in the same env column; steps of an earlier episode and slots that the circular buffer has already
    overwritten are masked. Memory per transition therefore does not grow with ``history_length``.

    It also keeps a cluster label per transition (-1 until a clustering labels it, see :meth:`set_labels`).
    Once labels exist, a share ``cluster_sample_ratio`` of each batch is drawn evenly across the non-empty
    clusters (a cluster smaller than its share is drawn with replacement) and the rest uniformly; transitions
    added since the last clustering are unlabelled and only reach batches through the uniform part.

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
    :param cluster_sample_ratio: Share of each batch drawn evenly across clusters once labels exist (0: uniform)
    :param n_steps: steps of the n-step returns (1: one-step samples only). A segment stops early at the end of its
        episode (a termination, a truncation, the start of a new episode after a resume) and at the newest stored
        transition, as SB3's ``NStepReplayBuffer`` does
    :param gamma: the discount of the n-step returns
    """

    # The values of a buffer pickled before n-step returns existed (unpickling skips __init__)
    n_steps: int = 1
    gamma: float = 0.99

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
        cluster_sample_ratio: float = 0.0,
        n_steps: int = 1,
        gamma: float = 0.99,
    ):
        check_optimize_memory_usage(optimize_memory_usage)
        check_history_length(history_length)
        check_cluster_sample_ratio(cluster_sample_ratio)
        check_positive_int(n_steps=n_steps)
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
        self.n_steps = n_steps
        self.gamma = gamma
        # Steps of the same episode before each stored transition: enough to rebuild every window
        self.episode_steps = np.zeros((self.buffer_size, self.n_envs), dtype=np.int32)
        self._current_episode_steps = np.zeros(self.n_envs, dtype=np.int32)
        self.cluster_sample_ratio = cluster_sample_ratio
        self.labels = np.full((self.buffer_size, self.n_envs), -1, dtype=LABEL_DTYPE)
        # Flat indices (slot * n_envs + env) of each cluster's members, as labelled; overwritten ones are pruned lazily
        self._cluster_members: list[np.ndarray] = []

    def reset(self) -> None:
        """Empty the buffer: transitions, episode steps and cluster labels."""
        super().reset()
        # BaseBuffer.__init__ calls reset() before these exist
        if hasattr(self, "_current_episode_steps"):
            self._current_episode_steps[:] = 0
            self.episode_steps[:] = 0
            self.labels[:] = -1
            self._cluster_members = []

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
        """
        Store one transition per env, with the number of steps of its episode that came before it.

        :param obs: observations, ``(n_envs, *obs_shape)``
        :param next_obs: next observations, ``(n_envs, *obs_shape)``
        :param action: actions, scaled as the policy outputs them, (n_envs, action_dim)
        :param reward: rewards, (n_envs,)
        :param done: terminations or truncations, (n_envs,): the next step of that env starts a new episode
        :param infos: the envs' infos (``TimeLimit.truncated`` marks a timeout)
        """
        self.episode_steps[self.pos] = self._current_episode_steps
        self.labels[self.pos] = -1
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
        :return: the samples, as float32 tensors on the buffer's device (with the n-step fields when ``n_steps > 1``)
        """
        samples = self.one_step_samples(batch_inds, env_indices, env)
        if self.n_steps == 1:
            return samples
        steps = self.n_step_segments(batch_inds, env_indices)
        offsets = np.arange(self.n_steps)
        slots = (batch_inds[:, None] + offsets[None, :]) % self.buffer_size
        in_segment = offsets[None, :] <= steps[:, None] - 1
        rewards = self._normalize_reward(self.rewards[slots, env_indices[:, None]], env).astype(np.float32)
        discounted = np.where(in_segment, rewards * (self.gamma ** offsets.astype(np.float32)), 0.0).astype(np.float32)
        returns = discounted.sum(axis=1, keepdims=True, dtype=np.float32)
        discounts = (self.gamma ** steps.astype(np.float32)).reshape(-1, 1).astype(np.float32)
        last = self.one_step_samples((batch_inds + steps - 1) % self.buffer_size, env_indices, env)
        return samples._replace(
            discounts=self.to_torch(discounts, copy=False), returns=self.to_torch(returns, copy=False), last=last
        )

    def n_step_segments(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """
        How many steps each transition's n-step segment takes: up to ``n_steps``, ending early with the last
        transition of its episode or with the newest stored transition (whose successor is not stored yet).

        :param batch_inds: buffer slots of the first transitions, shape (batch,)
        :param env_indices: env column of each, shape (batch,)
        :return: (batch,) the number of transitions in each segment, from 1 to ``n_steps``
        """
        offsets = np.arange(self.n_steps)
        slots = (batch_inds[:, None] + offsets[None, :]) % self.buffer_size
        envs = env_indices[:, None]
        # A transition ends its episode when the one stored after it starts a new one (episode_steps 0): after a
        # termination or truncation, and where a resumed run ended its stopped episodes
        following = self.episode_steps[(slots + 1) % self.buffer_size, envs]
        ends = (following == 0) | (slots == (self.pos - 1) % self.buffer_size)
        first_end = np.where(ends.any(axis=1), ends.argmax(axis=1), self.n_steps - 1)
        return first_end + 1

    def one_step_samples(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> MultiViewReplayBufferSamples:
        """
        :meth:`get_samples` without the n-step fields, whatever ``n_steps`` is (what clustering reads).

        :param batch_inds: buffer slots, shape (batch,)
        :param env_indices: env columns, shape (batch,)
        :param env: VecNormalize wrapper whose statistics normalize observations and rewards, if any
        :return: the samples, with their windows
        """
        slots, valid = self.window_indices(batch_inds, env_indices)
        # ``take`` on flat (slot, env) rows gathers several times faster than indexing two axes
        rows = (slots * self.n_envs + env_indices[:, None]).reshape(-1)
        observations = self.observations.reshape(-1, *self.obs_shape).take(rows, axis=0)
        # Normalise before masking so that padding stays exactly zero
        obs_window = self._normalize_obs(observations, env).astype(np.float32, copy=False)
        obs_window = obs_window.reshape(*slots.shape, *self.obs_shape)
        action_window = self.actions.reshape(-1, self.action_dim).take(rows, axis=0).astype(np.float32, copy=False)
        action_window = action_window.reshape(*slots.shape, self.action_dim)
        padding = ~valid
        obs_window[padding] = 0.0
        action_window[padding] = 0.0
        mask = valid.astype(np.float32)
        n = self.history_length
        # One tensor per window; the current and next windows are views of it, offset by one step.
        # The arrays are fresh copies (fancy indexing): no need to copy them again
        obs_window, action_window, mask = (self.to_torch(array, copy=False) for array in (obs_window, action_window, mask))
        next_observations = self._normalize_obs(self.next_observations[batch_inds, env_indices], env).astype(np.float32)
        # Only use dones that are not due to timeouts (timeouts stay zero unless handle_timeout_termination)
        dones = (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1)
        rewards = self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env).astype(np.float32)
        return MultiViewReplayBufferSamples(
            observations=obs_window[:, n],
            actions=action_window[:, n],
            next_observations=self.to_torch(next_observations, copy=False),
            dones=self.to_torch(dones, copy=False),
            rewards=self.to_torch(rewards, copy=False),
            history_observations=obs_window[:, :n],
            history_actions=action_window[:, :n],
            history_mask=mask[:, :n],
            next_history_observations=obs_window[:, 1:],
            next_history_actions=action_window[:, 1:],
            next_history_mask=mask[:, 1:],
        )

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> MultiViewReplayBufferSamples:  # type: ignore[override]
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self.get_samples(batch_inds, env_indices, env)

    def stored_transitions(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Slots and env columns of every stored transition, slot-major (the order :meth:`set_labels` expects).

        :return: ``(batch_inds, env_indices)``, each of shape (size * n_envs,)
        """
        flat = np.arange(self.size() * self.n_envs)
        return flat // self.n_envs, flat % self.n_envs

    def stored_observations(self, env: VecNormalize | None = None) -> th.Tensor:
        """
        Every stored observation, normalised as the samples are.

        :param env: the VecNormalize wrapper whose statistics normalise them, if any
        :return: (size * n_envs, obs_dim) float32, on the buffer's device
        """
        observations = self.observations[: self.size()].reshape(self.size() * self.n_envs, -1)
        return self.to_torch(self._normalize_obs(observations, env).astype(np.float32, copy=False))

    def newest_observations(self, n_transitions: int, env: VecNormalize | None = None) -> np.ndarray:
        """
        The observations of the newest stored transitions, normalised as the samples are.

        :param n_transitions: how many, at most (across the envs)
        :param env: the VecNormalize wrapper whose statistics normalise them, if any
        :return: (n, obs_dim) float32, newest slot first
        """
        slots = min(-(-n_transitions // self.n_envs), self.size())
        indices = (self.pos - 1 - np.arange(slots)) % self.buffer_size
        observations = self.observations[indices].reshape(slots * self.n_envs, -1)[:n_transitions]
        return self._normalize_obs(observations, env).astype(np.float32, copy=False)

    def set_labels(self, labels: np.ndarray) -> None:
        """
        Label every stored transition with its cluster.

        :param labels: non-negative cluster indices, one per transition of :meth:`stored_transitions`, in that order
        """
        labels = np.asarray(labels).reshape(-1)
        n_stored = self.size() * self.n_envs
        if labels.shape[0] != n_stored or (labels.size and labels.min() < 0):
            raise ValueError(f"Expected {n_stored} non-negative labels (one per stored transition), got {labels.shape[0]}.")
        if labels.size and labels.max() >= MAX_CLUSTERS:
            raise ValueError(f"Labels must be below {MAX_CLUSTERS} (int16 storage), got {labels.max()}: use fewer clusters.")
        flat_labels = self.labels.reshape(-1)
        flat_labels[:] = -1
        flat_labels[:n_stored] = labels
        n_clusters = int(labels.max()) + 1 if labels.size else 0
        self._cluster_members = [np.flatnonzero(flat_labels == cluster) for cluster in range(n_clusters)]

    def _valid_members(self, cluster: int) -> np.ndarray:
        members = self._cluster_members[cluster]
        return members[self.labels.reshape(-1)[members] == cluster]

    def sample_per_cluster(self, n_samples: int) -> np.ndarray:
        """
        Flat indices (slot * n_envs + env) of ``n_samples`` labelled transitions, the same number from every
        non-empty cluster (the remainder goes to randomly chosen clusters).

        :param n_samples: number of transitions
        :return: the flat indices; fewer than ``n_samples`` (none) only when no labelled transition is left
        """
        flat_labels = self.labels.reshape(-1)
        while True:
            clusters = [c for c, members in enumerate(self._cluster_members) if len(members) > 0]
            if not clusters or n_samples <= 0:
                return np.zeros(0, dtype=np.int64)
            shares = np.full(len(clusters), n_samples // len(clusters))
            shares[np.random.choice(len(clusters), n_samples % len(clusters), replace=False)] += 1
            drawn = [self._draw(cluster, int(share)) for cluster, share in zip(clusters, shares, strict=True)]
            stale = [c for c, picks in zip(clusters, drawn, strict=True) if (flat_labels[picks] != c).any()]
            if not stale:
                return np.concatenate(drawn)
            # Members overwritten since the clustering are pruned only when one of them is drawn; then redraw
            for cluster in stale:
                self._cluster_members[cluster] = self._valid_members(cluster)

    def _draw(self, cluster: int, share: int) -> np.ndarray:
        members = self._cluster_members[cluster]
        if len(members) < share:
            return members[np.random.randint(0, len(members), size=share)]
        # Without replacement; rejection of repeats is cheap since share << len(members) in practice
        picks = np.unique(np.random.randint(0, len(members), size=share))
        while len(picks) < share:
            picks = np.unique(np.concatenate([picks, np.random.randint(0, len(members), size=share - len(picks))]))
        return members[np.random.permutation(picks)]

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> MultiViewReplayBufferSamples:  # type: ignore[override]
        """
        Sample a batch of transitions with their history windows: ``cluster_sample_ratio`` of it evenly across
        clusters once labels exist, the rest uniformly.

        :param batch_size: number of transitions
        :param env: VecNormalize wrapper to normalize observations and rewards, if any
        :return: the samples
        """
        n_cluster = int(round(self.cluster_sample_ratio * batch_size)) if self._cluster_members else 0
        flat = self.sample_per_cluster(n_cluster)
        n_uniform = batch_size - len(flat)
        upper_bound = self.buffer_size if self.full else self.pos
        batch_inds = np.concatenate([flat // self.n_envs, np.random.randint(0, upper_bound, size=n_uniform)])
        env_indices = np.concatenate([flat % self.n_envs, np.random.randint(0, self.n_envs, size=n_uniform)])
        return self.get_samples(batch_inds, env_indices, env)
