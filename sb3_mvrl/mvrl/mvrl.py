"""MVRL: TD3 on multi-view (history, present, future) features, with a history replay buffer."""

import io
import pathlib
import time
import warnings
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule
from torch.nn import functional as F

from sb3_mvrl.common.buffers import LABEL_DTYPE, MAX_CLUSTERS, MultiViewReplayBuffer, MultiViewReplayBufferSamples
from sb3_mvrl.common.clustering import MultiViewKMeans
from sb3_mvrl.common.history import HistoryState, push_history, reset_history
from sb3_mvrl.mvrl.policies import (
    MlpMultiViewPolicy,
    MultiViewActor,
    MultiViewCritic,
    MultiViewPolicy,
    check_spaces,
    future_loss,
)

SelfMVRL = TypeVar("SelfMVRL", bound="MVRL")


class MVRL(OffPolicyAlgorithm):
    """
    Multi-view reinforcement learning (MVRL) for tasks whose observation is not a sufficient state.

    The policy acts on three views of each step: the last ``history_length`` (observation, action) pairs,
    the current observation, and a learned prediction of what follows (next observation and reward). The
    updates are TD3's: twin critics with clipped double-Q, target policy smoothing, delayed actor and target
    updates; the future head adds an auxiliary loss. Paper: Li, Zhu, Wang, "Multi-view reinforcement learning
    for sequential decision-making with insufficient state information", IJMLC 2024.

    Defaults follow the paper where they make sense: ``history_length=15``, ``tau=0.02``, target policy noise
    0.2 clipped at 0.5, policy delay 2, batch size 256, and Gaussian exploration noise of standard deviation
    ``exploration_noise=0.1`` when no ``action_noise`` is given, and one learning rate of 3e-4 for the whole
    policy. A faster rate for the heads with a slower history encoder (``history_learning_rate``, the policy's
    ``history_gain``) narrows the gap to TD3 on fully observed tasks but costs more on partially observed ones
    (docs/design.md), so it is an option, not the default.

    Clustering is off by default: with it the return was 13% lower over four tuning seeds of
    HalfCheetahNoVel-v5 and level on PendulumNoVel-v1 (docs/design.md). ``cluster_sample_ratio > 0`` turns it
    on: every ``cluster_freq`` steps the stored transitions are clustered by multi-view k-means over their three
    views, as the paper defines them: the history encoding of the window, the present encoding of o_t with
    the action a_t, and the present encoding of the stored next observation o_{t+1} with the reward r_t. From then
    on a share ``cluster_sample_ratio`` of every batch is drawn evenly across the clusters, the rest
    uniformly. The paper instead copies up to N / (2k) transitions per cluster into a second buffer and
    samples whole batches from it on a fraction i / (2i + 16) of the updates (i = min(t // 1e5, 5)): about
    6% of the updates at 100k steps, 19% after 500k, 15% on average up to 1M. Mixing the cluster-balanced
    share into every batch gives the same expected share (``cluster_sample_ratio=0.15``, the paper's setting)
    without storing any transition twice and with a steadier mix from update to update. ``batch_size_growth=True``
    adds the paper's batch growth: ``batch_size * (k + 8) / 8`` after k clusterings, capped at 4 * ``batch_size``.

    :param policy: The policy model to use (``"MlpMultiViewPolicy"`` or a ``MultiViewPolicy`` subclass)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate for Adam, the same for actor and critic; can be a schedule
    :param history_learning_rate: learning rate of the history encoder (GRU and its LayerNorm), in actor and
        critic; can be a schedule; None: ``learning_rate``. A recurrent encoder often needs a smaller one than
        the MLP heads, or its fast-changing output destabilises them (RESeL, Luo et al. 2024)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps, or a tuple like ``(5, "step")``
        or ``(2, "episode")``
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps)
    :param action_noise: the exploration noise; None means Gaussian noise of std ``exploration_noise``
    :param exploration_noise: standard deviation of the default Gaussian exploration noise (0 turns it off)
    :param replay_buffer_class: a ``MultiViewReplayBuffer`` subclass (default: ``MultiViewReplayBuffer``)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: not supported (the buffer already stores each transition once)
    :param history_length: number of past (observation, action) pairs the policy sees
    :param policy_delay: the actor and the targets are updated once every ``policy_delay`` critic updates
    :param target_policy_noise: Standard deviation of Gaussian noise added to target policy (smoothing noise)
    :param target_noise_clip: Limit for absolute value of target policy smoothing noise
    :param future_coef: weight of the future head's auxiliary loss
    :param n_clusters: number of clusters of the multi-view clustering
    :param cluster_freq: environment steps between two clusterings of the replay buffer
    :param cluster_sample_ratio: share of each batch drawn evenly across clusters (0, the default: no clustering;
        0.15: the paper's setting)
    :param batch_size_growth: grow the batch size after each clustering, as in the paper
    :param clustering_kwargs: keyword arguments for ``MultiViewKMeans`` (``n_init``, ``max_fit_samples``, ...)
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (``net_arch``,
        ``views``, ``history_hidden_size``, ``history_chunk_size``, ``share_features_extractor``, ...)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpMultiViewPolicy": MlpMultiViewPolicy}
    policy: MultiViewPolicy
    actor: MultiViewActor
    actor_target: MultiViewActor
    critic: MultiViewCritic
    critic_target: MultiViewCritic
    replay_buffer: MultiViewReplayBuffer

    def __init__(
        self,
        policy: str | type[MultiViewPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        history_learning_rate: float | Schedule | None = None,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.02,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        exploration_noise: float = 0.1,
        replay_buffer_class: type[MultiViewReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        history_length: int = 15,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        future_coef: float = 1.0,
        n_clusters: int = 3,
        cluster_freq: int = 100_000,
        cluster_sample_ratio: float = 0.0,
        batch_size_growth: bool = False,
        clustering_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if optimize_memory_usage:
            raise ValueError(
                "MVRL does not support optimize_memory_usage=True (its replay buffer stores each transition once, "
                "whatever the history length). Pass optimize_memory_usage=False."
            )
        if replay_buffer_class is not None and not (
            isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, MultiViewReplayBuffer)
        ):
            raise ValueError(
                f"MVRL needs a replay buffer that rebuilds history windows, got {replay_buffer_class}. "
                "Pass replay_buffer_class=None or a subclass of sb3_mvrl.MultiViewReplayBuffer."
            )
        # Clustering is off by default: settings that only act on clustering would be silently ignored
        clustering_only = (("batch_size_growth", batch_size_growth), ("clustering_kwargs", clustering_kwargs))
        ignored = [name for name, given in clustering_only if given]
        if cluster_sample_ratio == 0 and ignored:
            warnings.warn(
                f"{' and '.join(ignored)} act only with clustering on, which is off (cluster_sample_ratio=0, the "
                "default): pass cluster_sample_ratio > 0 (the paper's is 0.15) to turn it on.",
                stacklevel=2,
            )
        policy_kwargs = dict(policy_kwargs or {})
        if policy_kwargs.setdefault("history_length", history_length) != history_length:
            raise ValueError(
                f"policy_kwargs['history_length']={policy_kwargs['history_length']} differs from "
                f"history_length={history_length}: set it once, with MVRL(history_length=...)."
            )
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        for name, value in (("history_length", history_length), ("cluster_sample_ratio", cluster_sample_ratio)):
            if replay_buffer_kwargs.setdefault(name, value) != value:
                raise ValueError(
                    f"replay_buffer_kwargs['{name}']={replay_buffer_kwargs[name]} differs from {name}={value}: "
                    f"set it once, with MVRL({name}=...)."
                )
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class or MultiViewReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            # Checked in _setup_model with an error that names the fix
            supported_action_spaces=None,
            support_multi_env=True,
        )
        # A model built from an env id gets that env back on a plain MVRL.load(path) (see load)
        self.env_id = env if isinstance(env, str) else None
        self.history_length = history_length
        self.history_learning_rate = history_learning_rate
        self.exploration_noise = exploration_noise
        # The default noise is rebuilt from exploration_noise by _setup_model, on load too (see load)
        self._default_action_noise = action_noise is None
        self.policy_delay = policy_delay
        self.target_noise_clip = target_noise_clip
        self.target_policy_noise = target_policy_noise
        self.future_coef = future_coef
        self.n_clusters = n_clusters
        self.cluster_freq = cluster_freq
        self.cluster_sample_ratio = cluster_sample_ratio
        self.batch_size_growth = batch_size_growth
        self.clustering_kwargs = clustering_kwargs or {}
        self._n_clusterings = 0
        self._last_clustering_step = 0
        # Per-env windows of the training rollouts (kept apart from the states that predict() hands out)
        self._history: HistoryState | None = None

        if _init_setup_model:
            self._setup_model()

    def _check_params(self) -> None:
        """
        Check the values that ``__init__`` and ``load(**kwargs)`` set, before anything is built from them, so that a
        bad value fails at once rather than at the first update or clustering.
        """
        if self.history_length < 1:
            raise ValueError(f"history_length must be at least 1, got {self.history_length}.")
        if not 0.0 <= self.cluster_sample_ratio <= 1.0:
            raise ValueError(
                f"cluster_sample_ratio must be in [0, 1] (0 turns clustering off), got {self.cluster_sample_ratio}."
            )
        if self.n_clusters < 1 or self.cluster_freq < 1:
            raise ValueError(f"n_clusters and cluster_freq must be positive, got {self.n_clusters} and {self.cluster_freq}.")
        if self.n_clusters > MAX_CLUSTERS:
            raise ValueError(
                f"n_clusters={self.n_clusters} exceeds {MAX_CLUSTERS}, the most that the replay buffer's "
                f"{np.dtype(LABEL_DTYPE).name} cluster labels hold: pass n_clusters <= {MAX_CLUSTERS}."
            )
        for name in ("exploration_noise", "target_policy_noise", "target_noise_clip", "future_coef"):
            value = getattr(self, name)
            if value < 0:
                raise ValueError(f"{name} must be non-negative (0 turns it off), got {value}: pass {name}>=0.")
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be at least 1, got {self.policy_delay}.")
        if isinstance(self.history_learning_rate, (int, float)) and self.history_learning_rate <= 0:
            raise ValueError(
                f"history_learning_rate must be positive, got {self.history_learning_rate}: pass None to use learning_rate."
            )
        # Bad clustering settings fail now rather than at the first clustering, cluster_freq steps into training
        MultiViewKMeans(n_clusters=self.n_clusters, **self.clustering_kwargs).check_params()

    def _setup_model(self) -> None:
        # load(clustering_kwargs=None) means none, as in the constructor
        self.clustering_kwargs = self.clustering_kwargs or {}
        self._check_params()
        check_spaces(self.observation_space, self.action_space)
        # Equal at construction; MVRL.load(path, history_length=k) would otherwise build the saved policy and
        # buffer while the model says k
        for kwargs_name in ("policy_kwargs", "replay_buffer_kwargs"):
            saved = getattr(self, kwargs_name).get("history_length", self.history_length)
            if saved != self.history_length:
                raise ValueError(
                    f"history_length={self.history_length} differs from the {kwargs_name}['history_length']={saved} "
                    "of the saved model, which its networks and replay buffer are built for: load without "
                    "history_length (or train a new model with MVRL(history_length=...))."
                )
        # The model's value wins over one saved with the model (e.g. MVRL.load(..., cluster_sample_ratio=0))
        self.replay_buffer_kwargs["cluster_sample_ratio"] = self.cluster_sample_ratio
        super()._setup_model()
        self.history_lr_schedule = (
            self.lr_schedule if self.history_learning_rate is None else FloatSchedule(self.history_learning_rate)
        )
        if self._default_action_noise:
            assert isinstance(self.action_space, spaces.Box)
            action_dim = int(np.prod(self.action_space.shape))
            sigma = self.exploration_noise * np.ones(action_dim)
            self.action_noise = NormalActionNoise(np.zeros(action_dim), sigma) if self.exploration_noise > 0 else None
        self._create_aliases()

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.actor_target = self.policy.actor_target
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        # Polyak pairs, listed once: loading a model copies into these same tensors
        self._online_parameters = [*self.critic.parameters(), *self.actor.parameters()]
        self._actor_parameters = list(self.actor.parameters())
        self._target_parameters = [*self.critic_target.parameters(), *self.actor_target.parameters()]

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        # The condition under which SB3 resets the envs
        envs_reset = reset_num_timesteps or self._last_obs is None
        if reset_num_timesteps:
            self._last_clustering_step = 0
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        # SB3 has turned total_timesteps into the step at which this call ends
        if self.cluster_sample_ratio > 0 and self._last_clustering_step + self.cluster_freq > self._total_timesteps:
            first = self._last_clustering_step + self.cluster_freq
            warnings.warn(
                f"Clustering is on (cluster_sample_ratio={self.cluster_sample_ratio}) but learn() ends at step "
                f"{self._total_timesteps}, before the first clustering at step {first}: every batch is sampled "
                "uniformly. Lower cluster_freq (e.g. total_timesteps / 10) or pass cluster_sample_ratio=0 to turn "
                "clustering off.",
                stacklevel=4,
            )
        if envs_reset or self._history is None:
            # The envs were reset: every env starts a new episode, in the windows and in the buffer
            self._history = self.policy.initial_state(self.n_envs)
            self.replay_buffer.start_new_episodes()
        return result

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        # As SB3's, but the policy acts on the training windows
        if self.num_timesteps < learning_starts:
            scaled_action = self.policy.scale_action(np.array([self.action_space.sample() for _ in range(n_envs)]))
        else:
            assert self._last_obs is not None and self._history is not None, "self._last_obs was not set"
            # predict() without its checks and mode switch (no layer of the policy depends on the mode)
            obs_tensor, _ = self.policy.obs_to_tensor(self._last_obs)
            scaled_action = self.policy.act(obs_tensor, self._history)  # type: ignore[arg-type]
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        assert self._history is not None
        # The window gets the observation acted on (normalised, as the buffer's samples are) and the scaled action stored
        self._history = push_history(self._history, self._last_obs, buffer_action)  # type: ignore[arg-type]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._history = reset_history(self._history, dones)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """
        Load a replay buffer saved by ``save_replay_buffer``; it samples with this model's ``cluster_sample_ratio``.

        The buffer is checked before it replaces the model's: a buffer that does not fit raises a ``ValueError``
        and leaves the model as it was.

        :param path: path of the pickled replay buffer
        :param truncate_last_traj: end the episodes the buffer was saved in the middle of, so that the next transitions
            start new history windows instead of reaching back into steps of the saved run that the envs now running
            did not take. Pass False only to go on with the very envs whose steps the buffer ends with.
        """
        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, MultiViewReplayBuffer):
            raise ValueError(
                f"MVRL needs a MultiViewReplayBuffer, {path} holds a {type(buffer).__name__}: load a buffer saved by "
                "MVRL.save_replay_buffer."
            )
        expected = {
            "history_length": self.history_length,
            "n_envs": self.n_envs,
            "observation_space": self.observation_space,
            "action_space": self.action_space,
        }
        for name, value in expected.items():
            if getattr(buffer, name) != value:
                raise ValueError(
                    f"The replay buffer in {path} has {name}={getattr(buffer, name)}, the model {value}: load a buffer "
                    "saved by a model with the same settings and env."
                )
        buffer.device = self.device
        # Sampling follows the model's setting, not the one the buffer was saved with
        buffer.cluster_sample_ratio = self.cluster_sample_ratio
        if truncate_last_traj:
            buffer.start_new_episodes()
        self.replay_buffer = buffer

    def _on_step(self) -> None:
        due = self.num_timesteps - self._last_clustering_step >= self.cluster_freq
        # k-means needs at least n_clusters transitions; until then the schedule waits
        if self.cluster_sample_ratio > 0 and due and self.replay_buffer.size() * self.n_envs >= self.n_clusters:
            self._last_clustering_step = self.num_timesteps
            self.cluster_replay_buffer()

    @th.no_grad()
    def clustering_views(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> list[th.Tensor]:
        """
        The three views of stored transitions, embedded by the critic's encoder: the history encoding of the
        window (left out without a history view), the present encoding of the observation joined with the
        action, and the present encoding of the stored next observation joined with the reward. Without a
        present view, observations enter raw.

        :param batch_inds: buffer slots
        :param env_indices: env columns
        :return: one (batch, dim) tensor per view, in the order history, present, future
        """
        self.policy.set_training_mode(False)
        data = self.replay_buffer.get_samples(batch_inds, env_indices, env=self._vec_normalize_env)
        extractor = self.critic.features_extractor
        views = []
        if "history" in self.policy.views:
            window = (data.history_observations, data.history_actions, data.history_mask)
            views.append(extractor.encode_views(data.observations, *window)["history"])
        views.append(th.cat([extractor.encode_observation(data.observations), data.actions], dim=1))
        views.append(th.cat([extractor.encode_observation(data.next_observations), data.rewards], dim=1))
        return views

    def cluster_replay_buffer(self, chunk_size: int = 8192) -> None:
        """
        Cluster every stored transition by multi-view k-means of its view embeddings, label the buffer and log
        ``cluster/*``: fitted on a sample of the transitions, then every transition is labelled in chunks.

        :param chunk_size: transitions embedded at a time
        """
        start = time.perf_counter()
        batch_inds, env_indices = self.replay_buffer.stored_transitions()
        kmeans = MultiViewKMeans(
            **{
                "n_clusters": self.n_clusters,
                "device": self.device,
                "seed": int(np.random.randint(2**31)),
                **self.clustering_kwargs,
            }
        )
        max_fit = kmeans.max_fit_samples or len(batch_inds)
        fit_rows = np.random.choice(len(batch_inds), min(max_fit, len(batch_inds)), replace=False)
        fit_views = [
            th.cat(parts)
            for parts in zip(
                *(
                    self.clustering_views(batch_inds[rows], env_indices[rows])
                    for rows in np.array_split(fit_rows, -(-len(fit_rows) // chunk_size))
                ),
                strict=True,
            )
        ]
        kmeans.fit(fit_views)
        labels = np.concatenate(
            [
                kmeans.predict(self.clustering_views(batch_inds[i : i + chunk_size], env_indices[i : i + chunk_size]))
                for i in range(0, len(batch_inds), chunk_size)
            ]
        )
        self.replay_buffer.set_labels(labels)
        self._n_clusterings += 1
        sizes = np.bincount(labels, minlength=self.n_clusters)
        for cluster, size in enumerate(sizes):
            self.logger.record(f"cluster/size_{cluster}", int(size))
        view_names = (["history"] if "history" in self.policy.views else []) + ["present", "future"]
        for name, weight in zip(view_names, kmeans.view_weights_, strict=True):
            self.logger.record(f"cluster/view_weight_{name}", float(weight))
        self.logger.record("cluster/inertia", float(kmeans.inertia_))
        self.logger.record("cluster/seconds", time.perf_counter() - start)
        self.logger.record("cluster/n_clusterings", self._n_clusterings)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """
        TD3's updates on multi-view features: twin critics and the future head's auxiliary loss every step, the
        actor and the Polyak update of the targets every ``policy_delay`` steps.

        :param gradient_steps: number of gradient steps
        :param batch_size: minibatch size (grown after each clustering with ``batch_size_growth``)
        """
        if self.batch_size_growth:
            batch_size = min(batch_size * (self._n_clusterings + 8) // 8, 4 * batch_size)
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        # Detached loss tensors, read once at the end: no host sync per gradient step
        losses: dict[str, list[th.Tensor]] = {"actor_loss": [], "critic_loss": [], "future_loss": []}
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if self.policy.history_scale is not None:
                # Before the passes below, so that the encoders and their targets read this step's windows alike
                self.policy.history_scale.update(data.observations)
            features, future_targets = self._critic_step(data, losses)
            if self._n_updates % self.policy_delay == 0:
                self._actor_step(data, features, future_targets, losses)
                with th.no_grad():
                    # SB3's polyak_update in one multi-tensor call: target += tau * (online - target)
                    th._foreach_lerp_(self._target_parameters, self._online_parameters, self.tau)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in losses.items():
            if len(values) > 0:
                # The mean of the float values, as SB3 logs it
                self.logger.record(f"train/{name}", np.mean(th.stack(values).tolist()))

    def _target_q_values(self, data: MultiViewReplayBufferSamples) -> th.Tensor:
        """
        TD3's target: target policy smoothing and clipped double-Q, on the target encoders' features.

        :param data: the batch
        :return: (batch, 1) target Q-values, without gradient
        """
        following = (data.next_observations, data.next_history_observations, data.next_history_actions, data.next_history_mask)
        with th.no_grad():
            next_features = self.critic_target.features_extractor(*following)
            shared = self.actor.features_extractor is None
            next_actor_features = next_features if shared else self.policy.actor_features(*following, target=True)
            noise = (
                data.actions.clone()
                .normal_(0, self.target_policy_noise)
                .clamp(-self.target_noise_clip, self.target_noise_clip)
            )
            next_actions = (self.actor_target(next_actor_features) + noise).clamp(-1, 1)
            next_q_values = th.cat(self.critic_target(next_features, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            return data.rewards + (1 - data.dones) * self.gamma * next_q_values

    def _critic_step(
        self, data: MultiViewReplayBufferSamples, losses: dict[str, list[th.Tensor]]
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor] | None]:
        """
        One gradient step of the critic: the critic loss and the future head's auxiliary loss train the critic's
        encoder end to end.

        :param data: the batch
        :param losses: where the detached losses go
        :return: the critic encoder's features (detached, computed before the step) and the future head's targets
            (None without a future view)
        """
        target_q_values = self._target_q_values(data)
        current = (data.observations, data.history_observations, data.history_actions, data.history_mask)
        features = self.critic.features_extractor(*current)
        # One pass gives the Q-values and the future prediction they read (the critic's action-aware head)
        q_values, prediction = self.critic.q_values_and_prediction(features, data.actions)
        critic_loss = sum(F.mse_loss(q, target_q_values) for q in q_values)
        assert isinstance(critic_loss, th.Tensor)
        losses["critic_loss"].append(critic_loss.detach())
        loss = critic_loss
        future_targets = None
        if prediction is not None:
            future_targets = self.policy.future_targets(data.next_observations, data.rewards, update=True)
            critic_future_loss = future_loss(prediction, *future_targets)
            losses["future_loss"].append(critic_future_loss.detach())
            loss = loss + self.future_coef * critic_future_loss
        self.critic.optimizer.zero_grad()
        loss.backward()
        self.critic.optimizer.step()
        return features.detach(), future_targets

    def _actor_step(
        self,
        data: MultiViewReplayBufferSamples,
        critic_features: th.Tensor,
        future_targets: tuple[th.Tensor, th.Tensor] | None,
        losses: dict[str, list[th.Tensor]],
    ) -> None:
        """
        One gradient step of the actor, on the first Q-network. The actor loss never trains the critic: its encoder's
        features come detached from the critic step (a one-step lag that saves a GRU pass per actor update), and the
        backward pass stops at the actor's parameters, so that no gradient of the critic's weights is computed only
        to be thrown away.

        :param data: the batch
        :param critic_features: the critic encoder's features, from :meth:`_critic_step`
        :param future_targets: the future head's targets, from :meth:`_critic_step`
        :param losses: where the detached losses go
        """
        shared = self.actor.features_extractor is None
        current = (data.observations, data.history_observations, data.history_actions, data.history_mask)
        actor_features = critic_features if shared else self.policy.actor_features(*current)
        actor_loss = -self.critic.q1_forward(critic_features, self.actor(actor_features)).mean()
        losses["actor_loss"].append(actor_loss.detach())
        if not shared:
            # The actor's own encoder learns the action-free future head, if it has one
            assert self.actor.features_extractor is not None
            actor_prediction = self.actor.features_extractor.future_prediction(actor_features)
            if actor_prediction is not None:
                # The actor's head exists only where the critic's does, so the targets are there
                assert future_targets is not None
                actor_loss = actor_loss + self.future_coef * future_loss(actor_prediction, *future_targets)
        self.actor.optimizer.zero_grad()
        actor_loss.backward(inputs=self._actor_parameters)
        self.actor.optimizer.step()

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        """
        Set the learning rates from their schedules: ``learning_rate`` everywhere, then ``history_learning_rate``
        on the history encoder's parameter groups.

        :param optimizers: the optimizers to update
        """
        super()._update_learning_rate(optimizers)
        history_lr = self.history_lr_schedule(self._current_progress_remaining)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in optimizer.param_groups:
                if group.get("name") == "history":
                    group["lr"] = history_lr
        self.logger.record("train/history_learning_rate", history_lr)

    def learn(
        self: SelfMVRL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "MVRL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMVRL:
        """
        Return a trained model, as every SB3 algorithm's ``learn``.

        :param total_timesteps: the number of env steps to train for
        :param callback: callback(s) called at every step
        :param log_interval: the number of episodes before logging
        :param tb_log_name: the name of the run for tensorboard
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich
        :return: the trained model
        """
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMVRL],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfMVRL:
        """
        Load the model from a zip-file, as every SB3 algorithm does.

        One addition: a model that was created from an env id (``MVRL(policy, "Pendulum-v1")``), has not been given
        another env since (``set_env``) and is loaded without ``env`` gets a new env of that id, so that
        ``model.get_env()`` works right away; if that id cannot be made here, it loads without an env and warns. A
        model built on an env object (wrappers, VecNormalize, ...) needs that env passed, as in SB3.

        :param path: path to the file (or a file-like) where to load the agent from
        :param env: the new environment to run the loaded model on
        :param device: Device on which the code should run
        :param custom_objects: objects to replace upon loading, as in SB3
        :param print_system_info: print system info from the saved model and the current system
        :param force_reset: force a call to ``reset()`` before training
        :param kwargs: extra arguments to change the model when loading. ``cluster_sample_ratio`` and
            ``exploration_noise`` apply to the loaded model as they would at construction; ``history_length``, which
            the saved networks are built for, raises a ``ValueError`` if it differs from the saved one
        :return: the new model
        """
        if "action_noise" in kwargs:
            # A noise passed here replaces the saved one; None means the default, as in the constructor
            kwargs["_default_action_noise"] = kwargs["action_noise"] is None
        model = super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        if env is not None:
            # The model now runs on the env passed here: a later plain load must not bring back the saved id's env
            model.env_id = None
        elif model.env_id is not None:
            env_id = model.env_id
            try:
                new_env = maybe_make_env(env_id, model.verbose)
            except (gym.error.Error, ImportError) as error:
                # As SB3 does without a saved env: the model still predicts, and learn() asks for an env
                warnings.warn(
                    f"The model was created from env id {env_id!r}, which cannot be made here ({error}): it is loaded "
                    "without an env. Pass env=... to MVRL.load to train it or to call get_env().",
                    stacklevel=2,
                )
            else:
                model.set_env(new_env, force_reset=force_reset)
                model.env_id = env_id
        return model

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        Set the env to train on, as in SB3. The model then no longer runs on the env made from its env id, so a plain
        ``MVRL.load(path)`` of what it saves next loads without an env, as SB3 does, instead of re-creating that env.

        :param env: The environment for learning a policy
        :param force_reset: Force call to ``reset()`` before training
        """
        super().set_env(env, force_reset=force_reset)
        self.env_id = None

    def _excluded_save_params(self) -> list[str]:
        aliases = ["actor", "critic", "actor_target", "critic_target", "_online_parameters", "_target_parameters"]
        aliases.append("_actor_parameters")
        return [*super()._excluded_save_params(), *aliases]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "actor.optimizer", "critic.optimizer"]
        return state_dicts, []
