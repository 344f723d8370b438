"""
What MVRL and MVSAC share as off-policy algorithms: the history replay buffer and the training windows, clustering,
the checks of their settings, the learning-rate groups, save/load, and the skeleton of ``train()``. A subclass
writes its own update only (:meth:`MultiViewOffPolicyAlgorithm._train_step`).
"""

import contextvars
import io
import pathlib
import time
import warnings
from abc import abstractmethod
from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule
from torch.nn import functional as F

from sb3_mvrl.common import defaults
from sb3_mvrl.common.buffers import LABEL_DTYPE, MAX_CLUSTERS, MultiViewReplayBuffer, MultiViewReplayBufferSamples
from sb3_mvrl.common.checks import (
    check_cluster_sample_ratio,
    check_history_length,
    check_non_negative,
    check_optimize_memory_usage,
    check_positive_int,
)
from sb3_mvrl.common.clustering import MultiViewKMeans
from sb3_mvrl.common.deprecation import warn_deprecated_options
from sb3_mvrl.common.history import HistoryState, non_finite_message, push_history, reset_history
from sb3_mvrl.common.policies import MultiViewBasePolicy
from sb3_mvrl.common.torch_layers import MultiViewCritic, check_spaces, future_loss, symlog

SelfMultiViewOffPolicyAlgorithm = TypeVar("SelfMultiViewOffPolicyAlgorithm", bound="MultiViewOffPolicyAlgorithm")

Losses = dict[str, list[th.Tensor]]


# Set while load() builds a model from its file (SB3's load constructs it with _init_setup_model=False)
_loading: contextvars.ContextVar[bool] = contextvars.ContextVar("loading", default=False)


class MultiViewOffPolicyAlgorithm(OffPolicyAlgorithm):
    """
    The base of the multi-view off-policy algorithms (MVRL, MVSAC): everything but the update.

    The policy acts on the last ``history_length`` (observation, action) pairs, the current observation and a
    learned prediction of what follows; the replay buffer stores each transition once and rebuilds the windows at
    sample time. Clustering (``cluster_sample_ratio > 0``) labels the stored transitions by multi-view k-means every
    ``cluster_freq`` steps and draws that share of every batch evenly across the clusters (see MVRL's docstring).

    :param policy: The policy model to use
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate for Adam, the same for actor and critic; can be a schedule
    :param history_learning_rate: learning rate of the history encoder (GRU and its LayerNorm), in actor and
        critic; can be a schedule; None: ``learning_rate``
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps, or a tuple like ``(5, "step")``
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps)
    :param action_noise: the action noise type (None for no action noise)
    :param replay_buffer_class: a ``MultiViewReplayBuffer`` subclass (default: ``MultiViewReplayBuffer``)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: not supported (the buffer already stores each transition once)
    :param n_steps: n-step returns for the critic's target, as SB3's ``n_steps`` (1: the one-step target); the target
        reads the window that ends at step t+n-1 and stops at an episode end, and the future head keeps its one-step
        targets
    :param history_length: number of past (observation, action) pairs the policy sees
    :param future_coef: weight of the future head's auxiliary loss
    :param n_clusters: number of clusters of the multi-view clustering
    :param cluster_freq: environment steps between two clusterings of the replay buffer
    :param cluster_sample_ratio: share of each batch drawn evenly across clusters (0: no clustering)
    :param batch_size_growth: grow the batch size after each clustering, as in the paper; deprecated (never run),
        removed in sb3_mvrl 0.2.0
    :param clustering_kwargs: keyword arguments for ``MultiViewKMeans``
    :param stats_window_size: Window size for the rollout logging
    :param allow_non_finite: let NaN and infinite observations, rewards and actions into the windows and the replay
        buffer instead of stopping ``learn()`` and ``predict()`` with an error (for observations that carry NaN on
        purpose); a NaN then stays in each window that holds it until the window is cleared or the step leaves it
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param sde_support: Whether the model supports gSDE
    """

    policy: MultiViewBasePolicy
    critic: MultiViewCritic
    critic_target: MultiViewCritic
    replay_buffer: MultiViewReplayBuffer
    # The Polyak pairs of _polyak_update, listed once by the subclass's _create_aliases
    _online_parameters: list[th.nn.Parameter]
    _target_parameters: list[th.nn.Parameter]
    # The losses that train() logs, as ``train/{name}`` (the mean over the call's gradient steps)
    _loss_names: tuple[str, ...] = ("actor_loss", "critic_loss", "future_loss")

    def __init__(
        self,
        policy: str | type[MultiViewBasePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule,
        history_learning_rate: float | Schedule | None,
        buffer_size: int,
        learning_starts: int,
        batch_size: int,
        tau: float,
        gamma: float,
        train_freq: int | tuple[int, str],
        gradient_steps: int,
        action_noise: ActionNoise | None,
        replay_buffer_class: type[MultiViewReplayBuffer] | None,
        replay_buffer_kwargs: dict[str, Any] | None,
        optimize_memory_usage: bool,
        n_steps: int,
        history_length: int,
        future_coef: float,
        n_clusters: int,
        cluster_freq: int,
        cluster_sample_ratio: float,
        batch_size_growth: bool,
        clustering_kwargs: dict[str, Any] | None,
        stats_window_size: int,
        allow_non_finite: bool,
        tensorboard_log: str | None,
        policy_kwargs: dict[str, Any] | None,
        verbose: int,
        seed: int | None,
        device: th.device | str,
        sde_support: bool = False,
    ):
        name = type(self).__name__
        check_optimize_memory_usage(optimize_memory_usage)
        if replay_buffer_class is not None and not (
            isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, MultiViewReplayBuffer)
        ):
            raise ValueError(
                f"{name} needs a replay buffer that rebuilds history windows, got {replay_buffer_class}. "
                "Pass replay_buffer_class=None or a subclass of sb3_mvrl.MultiViewReplayBuffer."
            )
        # Clustering is off by default: settings that only act on clustering would be silently ignored
        clustering_only = (("batch_size_growth", batch_size_growth), ("clustering_kwargs", clustering_kwargs))
        ignored = [option for option, given in clustering_only if given]
        if cluster_sample_ratio == 0 and ignored:
            warnings.warn(
                f"{' and '.join(ignored)} act only with clustering on, which is off (cluster_sample_ratio=0, the "
                "default): pass cluster_sample_ratio > 0 (the paper's is 0.15) to turn it on.",
                stacklevel=3,
            )
        # history_length is set once, on the algorithm, and handed to the policy and the buffer from there
        policy_kwargs = dict(policy_kwargs or {})
        if policy_kwargs.setdefault("history_length", history_length) != history_length:
            raise ValueError(
                f"policy_kwargs['history_length']={policy_kwargs['history_length']} differs from "
                f"history_length={history_length}: set it once, with {name}(history_length=...)."
            )
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        # n_steps and gamma reach the buffer from the model (set in _setup_model), never on their own
        for option, value in (("n_steps", n_steps), ("gamma", gamma)):
            if replay_buffer_kwargs.get(option, value) != value:
                raise ValueError(
                    f"replay_buffer_kwargs['{option}']={replay_buffer_kwargs[option]} differs from {option}={value}: "
                    f"set it once, with {name}({option}=...)."
                )
        for option, value in (("history_length", history_length), ("cluster_sample_ratio", cluster_sample_ratio)):
            if replay_buffer_kwargs.setdefault(option, value) != value:
                raise ValueError(
                    f"replay_buffer_kwargs['{option}']={replay_buffer_kwargs[option]} differs from {option}={value}: "
                    f"set it once, with {name}({option}=...)."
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
            sde_support=sde_support,
            # Checked in _setup_model with an error that names the fix
            supported_action_spaces=None,
            support_multi_env=True,
        )
        # A model built from an env id gets that env back on a plain load(path) (see load)
        self.env_id = env if isinstance(env, str) else None
        self.history_length = history_length
        self.history_learning_rate = history_learning_rate
        self.future_coef = future_coef
        self.n_clusters = n_clusters
        self.cluster_freq = cluster_freq
        self.cluster_sample_ratio = cluster_sample_ratio
        self.batch_size_growth = batch_size_growth
        self.clustering_kwargs = clustering_kwargs or {}
        self._n_clusterings = 0
        self._last_clustering_step = 0
        # SB3's own n-step buffer is not used (ours rebuilds the windows at t+n too): set after SB3's __init__
        self.n_steps = n_steps
        # The version of the defaults that the policy is built at: today's for a new model, whenever it is set up
        # (SB3's _init_setup_model=False and a later _setup_model() too); a loaded model's file gives its own, and a
        # file that names none was saved before versions were recorded
        self.policy_defaults_version = 0 if _loading.get() else defaults.POLICY_DEFAULTS_VERSION
        self.allow_non_finite = allow_non_finite
        # Per-env windows of the training rollouts (kept apart from the states that predict() hands out)
        self._history: HistoryState | None = None

    def _check_params(self) -> None:
        """
        Check the values that ``__init__`` and ``load(**kwargs)`` set, before anything is built from them, so that a
        bad value fails at once rather than at the first update or clustering. Subclasses add their own.
        """
        # Each algorithm's policy of the name "MlpMultiViewPolicy", or a subclass: MVRL's and MVSAC's differ in their
        # actor, and the other's would fail only at the first gradient step, after learning_starts
        expected = self.policy_aliases["MlpMultiViewPolicy"]
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, expected)):
            name = type(self).__name__
            raise ValueError(
                f"{name} needs a policy of class {expected.__name__} or a subclass, got {self.policy_class!r}: pass "
                f'"MlpMultiViewPolicy" (the name: {name}\'s own) or sb3_mvrl.{expected.__name__}.'
            )
        check_history_length(self.history_length)
        check_cluster_sample_ratio(self.cluster_sample_ratio)
        check_positive_int(n_clusters=self.n_clusters, cluster_freq=self.cluster_freq, n_steps=self.n_steps)
        if self.n_clusters > MAX_CLUSTERS:
            raise ValueError(
                f"n_clusters={self.n_clusters} exceeds {MAX_CLUSTERS}, the most that the replay buffer's "
                f"{np.dtype(LABEL_DTYPE).name} cluster labels hold: pass n_clusters <= {MAX_CLUSTERS}."
            )
        check_non_negative(future_coef=self.future_coef)
        if isinstance(self.history_learning_rate, (int, float)) and self.history_learning_rate <= 0:
            raise ValueError(
                f"history_learning_rate must be positive, got {self.history_learning_rate}: pass None to use learning_rate."
            )
        # Bad clustering settings fail now rather than at the first clustering, cluster_freq steps into training
        MultiViewKMeans(n_clusters=self.n_clusters, **self.clustering_kwargs).check_params()
        # Here, so that a model loaded with a deprecated setting warns as one built with it does
        warn_deprecated_options({"batch_size_growth": self.batch_size_growth}, {"batch_size_growth": False})

    def _setup_model(self) -> None:
        # A loaded model gets the options that it did not name at the values of its version, not today's defaults
        self.policy_kwargs = {**defaults.policy_defaults_before(self.policy_defaults_version), **self.policy_kwargs}
        # load(clustering_kwargs=None) means none, as in the constructor
        self.clustering_kwargs = self.clustering_kwargs or {}
        self._check_params()
        check_spaces(self.observation_space, self.action_space)
        # Equal at construction; load(path, history_length=k) would otherwise build the saved policy and buffer while
        # the model says k. Kwargs without it (load(custom_objects={"policy_kwargs": ...}), as SB3 users do with kwargs
        # that cannot be unpickled) get the model's, not the policy's and the buffer's own default
        for kwargs_name in ("policy_kwargs", "replay_buffer_kwargs"):
            saved = getattr(self, kwargs_name).setdefault("history_length", self.history_length)
            if saved != self.history_length:
                raise ValueError(
                    f"history_length={self.history_length} differs from the {kwargs_name}['history_length']={saved} "
                    "of the saved model, which its networks and replay buffer are built for: load without "
                    f"history_length (or train a new model with {type(self).__name__}(history_length=...))."
                )
        # The model's value wins over one saved with the model (e.g. load(..., cluster_sample_ratio=0))
        self.replay_buffer_kwargs["cluster_sample_ratio"] = self.cluster_sample_ratio
        # The buffer computes the n-step returns itself; one-step buffers are built exactly as before n_steps existed
        for option in ("n_steps", "gamma"):
            self.replay_buffer_kwargs.pop(option, None)
        if self.n_steps > 1:
            self.replay_buffer_kwargs.update(n_steps=self.n_steps, gamma=self.gamma)
        # SB3 warns that its n_steps is ignored with a replay buffer class of one's own: here the class handles it
        n_steps, self.n_steps = self.n_steps, 1
        try:
            super()._setup_model()
        finally:
            self.n_steps = n_steps
        self.policy.allow_non_finite = self.allow_non_finite
        self.history_lr_schedule = (
            self.lr_schedule if self.history_learning_rate is None else FloatSchedule(self.history_learning_rate)
        )
        self._create_aliases()

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        # What the actor's backward pass stops at: no gradient of the critic's weights is computed for the actor loss
        self._actor_parameters = list(self.actor.parameters())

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
        # The first observations, which the first transitions store; every later one is checked as it arrives
        first = self._last_original_obs if self._vec_normalize_env is not None else self._last_obs
        problem = None if self.allow_non_finite else non_finite_message(np.asarray(first, dtype=np.float64))
        if problem is not None:
            raise ValueError(
                f"learn() got a {problem} from env.reset(): wrap the env in SB3's VecCheckNan to find where it comes "
                "from and fix the env, or pass allow_non_finite=True if NaN are meant."
            )
        return result

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        # As SB3's, but the policy acts on the training windows (a stochastic actor samples)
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
        if not self.allow_non_finite:
            self._check_finite_transition(buffer_action, new_obs, reward, infos)
        # The window gets the observation acted on (normalised, as the buffer's samples are) and the scaled action stored
        self._history = push_history(self._history, self._last_obs, buffer_action)  # type: ignore[arg-type]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._history = reset_history(self._history, dones)

    def _check_finite_transition(
        self, buffer_action: np.ndarray, new_obs: np.ndarray, reward: np.ndarray, infos: list[dict[str, Any]]
    ) -> None:
        """
        Stop ``learn()`` at the first non-finite observation, reward or action, before it reaches the replay buffer and
        the windows: everything stored before it stays valid.

        :raises ValueError: naming the env, the dimensions and the fix
        """
        vec_normalize = self._vec_normalize_env
        # What the buffer would store: the raw values (VecNormalize clips an infinity into range)
        observations = vec_normalize.get_original_obs() if vec_normalize is not None else new_obs
        rewards = vec_normalize.get_original_reward() if vec_normalize is not None else reward
        checks = [("observation", observations, None), ("reward", np.reshape(rewards, (-1, 1)), None)]
        checks.append(("action", buffer_action, None))
        # The final observations of the episodes that ended at this step, which the buffer stores as next observations
        ended = [env for env, info in enumerate(infos) if info.get("terminal_observation") is not None]
        if ended:
            checks.append(("final observation", np.stack([infos[env]["terminal_observation"] for env in ended]), ended))
        # VecNormalize updated its statistics with the value before this check could see it
        stale = (
            " The VecNormalize statistics have read it too: build the fixed env with new ones, or load those saved before."
            if vec_normalize is not None
            else ""
        )
        for what, values, envs in checks:
            problem = non_finite_message(np.asarray(values, dtype=np.float64), what, envs)
            if problem is not None:
                raise ValueError(
                    f"learn() stopped at step {self.num_timesteps}: {problem}. Nothing of this step reached the replay "
                    f"buffer: the {self.replay_buffer.size() * self.n_envs} transitions stored before it are valid "
                    "(save_replay_buffer keeps them). Wrap the env in SB3's VecCheckNan to find where the value comes "
                    "from, fix the env and learn on (set_env, then learn(..., reset_num_timesteps=False)), or pass "
                    f"allow_non_finite=True if NaN are meant.{stale}"
                )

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
        name = type(self).__name__
        if not isinstance(buffer, MultiViewReplayBuffer):
            raise ValueError(
                f"{name} needs a MultiViewReplayBuffer, {path} holds a {type(buffer).__name__}: load a buffer saved by "
                f"{name}.save_replay_buffer."
            )
        expected = {
            "history_length": self.history_length,
            "n_envs": self.n_envs,
            "observation_space": self.observation_space,
            "action_space": self.action_space,
        }
        for option, value in expected.items():
            if getattr(buffer, option) != value:
                raise ValueError(
                    f"The replay buffer in {path} has {option}={getattr(buffer, option)}, the model {value}: load a "
                    "buffer saved by a model with the same settings and env."
                )
        buffer.device = self.device
        # Sampling follows the model's settings, not the ones the buffer was saved with (or without: before n_steps)
        buffer.cluster_sample_ratio = self.cluster_sample_ratio
        buffer.n_steps, buffer.gamma = self.n_steps, self.gamma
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
        data = self.replay_buffer.one_step_samples(batch_inds, env_indices, env=self._vec_normalize_env)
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

    @th.no_grad()
    def history_input_rms(self, n_transitions: int = 10_000) -> dict[str, Any] | None:
        """
        How the history GRU reads the newest observations: the root mean square per observed dimension, raw and as
        the GRU reads it (through the unit scale, or symlog), and the scale's divisor. A scale fitted on the exploration
        steps goes stale when the agent later reaches faster states: its scaled RMS then grows above the bound.

        :param n_transitions: the newest transitions of the replay buffer to read
        :return: ``transitions``, ``raw_rms``, ``divisor`` and ``scaled_rms`` (lists, one value per dimension), or None
            without a history view or before the first transition
        """
        if "history" not in self.policy.views or self.replay_buffer is None or self.replay_buffer.size() == 0:
            return None
        observations = th.as_tensor(self.replay_buffer.newest_observations(n_transitions, self._vec_normalize_env))
        history_scale = self.policy.history_scale
        divisor = th.ones(observations.shape[1]) if history_scale is None else history_scale.scale().cpu()
        scaled = symlog(observations) if self.policy.history_symlog else observations / divisor
        return {
            "transitions": int(observations.shape[0]),
            "raw_rms": observations.square().mean(dim=0).sqrt().tolist(),
            "divisor": divisor.tolist(),
            "scaled_rms": scaled.square().mean(dim=0).sqrt().tolist(),
        }

    def _optimizers(self) -> list[th.optim.Optimizer]:
        """
        :return: the optimizers whose learning rates follow the schedules (the actor's and the critic's)
        """
        return [self.actor.optimizer, self.critic.optimizer]

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """
        The updates, around the subclass's gradient step (:meth:`_train_step`): the batch size grown after each
        clustering, training mode, learning rates, then per step a batch with its windows and the history inputs'
        statistics; the losses are logged once at the end.

        :param gradient_steps: number of gradient steps
        :param batch_size: minibatch size (grown after each clustering with ``batch_size_growth``)
        """
        if self.batch_size_growth:
            batch_size = min(batch_size * (self._n_clusterings + 8) // 8, 4 * batch_size)
        self.policy.set_training_mode(True)
        self._update_learning_rate(self._optimizers())
        # Detached loss tensors, read once at the end: no host sync per gradient step
        losses: Losses = {name: [] for name in self._loss_names}
        history_scale = self.policy.history_scale
        # A fixed scale is fitted once, at the first update whose buffer holds a batch: with learning_starts >= batch_size
        # the first update, on the exploration steps; fewer steps are too few to measure, and the GRU reads them unscaled
        unfitted = history_scale is not None and history_scale.fixed and not history_scale.fitted
        if unfitted and self.replay_buffer.size() * self.n_envs >= self.batch_size:
            history_scale.fit(self.replay_buffer.stored_observations(self._vec_normalize_env))
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if history_scale is not None:
                # Before the passes below, so that the encoders and their targets read this step's windows alike
                history_scale.observe(data.observations)
            self._train_step(data, losses)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in losses.items():
            if len(values) > 0:
                # The mean of the float values, as SB3 logs it
                self.logger.record(f"train/{name}", np.mean(th.stack(values).tolist()))

    @abstractmethod
    def _train_step(self, data: MultiViewReplayBufferSamples, losses: Losses) -> None:
        """
        One gradient step of the algorithm on a batch.

        :param data: the batch, with its windows
        :param losses: where the detached losses go, by name (``_loss_names``)
        """

    @staticmethod
    def _current_inputs(data: MultiViewReplayBufferSamples) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        :param data: the batch
        :return: the encoders' inputs at step t: the observation and the window that ends at t-1
        """
        return data.observations, data.history_observations, data.history_actions, data.history_mask

    @staticmethod
    def _next_inputs(data: MultiViewReplayBufferSamples) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        :param data: the batch
        :return: the encoders' inputs at step t+1: the next observation and the window that ends at t
        """
        return data.next_observations, data.next_history_observations, data.next_history_actions, data.next_history_mask

    def _bootstrap(
        self, data: MultiViewReplayBufferSamples
    ) -> tuple[tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor], th.Tensor, th.Tensor, th.Tensor | float]:
        """
        What the critic's target reads: ``rewards + (1 - dones) * discounts * Q(inputs)``.

        :param data: the batch
        :return: the encoders' inputs to bootstrap from, the rewards, the dones and the discount: one-step (the next
            step, ``gamma``), or with ``n_steps > 1`` the step after the n-step segment (its next observation and the
            window that ends at its last transition), the segment's discounted rewards and ``gamma ** steps``
        """
        if data.last is None:
            return self._next_inputs(data), data.rewards, data.dones, self.gamma
        assert data.returns is not None and data.discounts is not None
        return self._next_inputs(data.last), data.returns, data.last.dones, data.discounts

    def _min_target_q(self, next_features: th.Tensor, next_actions: th.Tensor) -> th.Tensor:
        """
        :param next_features: the target critic encoder's features of the next step
        :param next_actions: the next actions, scaled to [-1, 1]
        :return: (batch, 1) the smallest of the target Q-networks' values (clipped double-Q)
        """
        next_q_values = th.cat(self.critic_target(next_features, next_actions), dim=1)
        next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
        return next_q_values

    def _critic_loss(self, q_values: tuple[th.Tensor, ...], target_q_values: th.Tensor) -> th.Tensor:
        """
        :param q_values: one (batch, 1) Q-value per Q-network
        :param target_q_values: (batch, 1) targets
        :return: the critic loss (TD3's: the sum of the Q-networks' mean squared errors)
        """
        critic_loss = sum(F.mse_loss(q, target_q_values) for q in q_values)
        assert isinstance(critic_loss, th.Tensor)
        return critic_loss

    def _critic_step(
        self, data: MultiViewReplayBufferSamples, target_q_values: th.Tensor, losses: Losses
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor] | None]:
        """
        One gradient step of the critic: the critic loss and the future head's auxiliary loss train the critic's
        encoder end to end.

        :param data: the batch
        :param target_q_values: (batch, 1) targets, without gradient
        :param losses: where the detached losses go
        :return: the critic encoder's features (detached, computed before the step) and the future head's targets
            (None without a future view)
        """
        features = self.critic.features_extractor(*self._current_inputs(data))
        # One pass gives the Q-values and the future prediction they read (the critic's action-aware head)
        q_values, prediction = self.critic.q_values_and_prediction(features, data.actions)
        critic_loss = self._critic_loss(q_values, target_q_values)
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

    def _actor_features(self, data: MultiViewReplayBufferSamples, critic_features: th.Tensor) -> th.Tensor:
        """
        :param data: the batch
        :param critic_features: the critic encoder's features, from :meth:`_critic_step`
        :return: the features the actor acts on: the critic's, detached, with a shared encoder; its own encoder's, with
            gradient, otherwise
        """
        shared = self.actor.features_extractor is None
        return critic_features if shared else self.policy.actor_features(*self._current_inputs(data))

    def _actor_step(
        self,
        actor_features: th.Tensor,
        actor_loss: th.Tensor,
        future_targets: tuple[th.Tensor, th.Tensor] | None,
        losses: Losses,
    ) -> None:
        """
        One gradient step of the actor on the algorithm's actor loss. The actor loss never trains the critic: its
        encoder's features come detached from the critic step (a one-step lag that saves a GRU pass per actor update),
        and the backward pass stops at the actor's parameters, so that no gradient of the critic's weights is computed
        only to be thrown away. An actor with its own encoder (``share_features_extractor=False``) trains it by the
        actor loss and the future head's auxiliary loss.

        :param actor_features: the features the actor acted on, from :meth:`_actor_features`
        :param actor_loss: the algorithm's actor loss on them, without the future head's auxiliary loss
        :param future_targets: the future head's targets, from :meth:`_critic_step`
        :param losses: where the detached losses go
        """
        losses["actor_loss"].append(actor_loss.detach())
        if self.actor.features_extractor is not None:
            # The actor's own encoder learns the action-free future head, if it has one
            actor_prediction = self.actor.features_extractor.future_prediction(actor_features)
            if actor_prediction is not None:
                # The actor's head exists only where the critic's does, so the targets are there
                assert future_targets is not None
                actor_loss = actor_loss + self.future_coef * future_loss(actor_prediction, *future_targets)
        self.actor.optimizer.zero_grad()
        actor_loss.backward(inputs=self._actor_parameters)
        self.actor.optimizer.step()

    @th.no_grad()
    def _polyak_update(self) -> None:
        """
        The soft update of the targets, ``target += tau * (online - target)``, as SB3's ``polyak_update`` but with
        ``lerp_``: one kernel per tensor instead of two.
        """
        for target, online in zip(self._target_parameters, self._online_parameters, strict=True):
            target.lerp_(online, self.tau)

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

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMultiViewOffPolicyAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfMultiViewOffPolicyAlgorithm:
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
        :param kwargs: extra arguments to change the model when loading; they are checked as at construction.
            ``history_length``, which the saved networks are built for, raises a ``ValueError`` if it differs from
            the saved one
        :return: the new model
        """
        token = _loading.set(True)
        try:
            model = super().load(
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        finally:
            _loading.reset(token)
        if env is not None:
            # The model now runs on the env passed here: a later plain load must not bring back the saved id's env
            model.env_id = None
        elif model.env_id is not None:
            env_id = model.env_id
            new_env = None
            try:
                new_env = model._wrap_env(maybe_make_env(env_id, model.verbose), model.verbose)
                # Seeded and reset as SB3 seeds and resets an env passed to load: the saved last observation is
                # another env's, so force_reset=False cannot apply to this one
                if model.seed is not None:
                    new_env.seed(model.seed)
                model.set_env(new_env, force_reset=True)
            except Exception as error:
                if new_env is not None:
                    new_env.close()
                # As SB3 does without a saved env: the model still predicts, and learn() asks for an env
                warnings.warn(
                    f"The model was created from env id {env_id!r}, which cannot be made here "
                    f"({type(error).__name__}: {error}): it is loaded without an env. Pass env=... to "
                    f"{cls.__name__}.load to train it or to call get_env().",
                    stacklevel=2,
                )
            else:
                model.env_id = env_id
        return model

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        Set the env to train on, as in SB3. The model then no longer runs on the env made from its env id, so a plain
        ``load(path)`` of what it saves next loads without an env, as SB3 does, instead of re-creating that env.

        :param env: The environment for learning a policy
        :param force_reset: Force call to ``reset()`` before training
        """
        super().set_env(env, force_reset=force_reset)
        self.env_id = None

    def _excluded_save_params(self) -> list[str]:
        aliases = ["actor", "critic", "critic_target", "_online_parameters", "_target_parameters", "_actor_parameters"]
        return [*super()._excluded_save_params(), *aliases]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "actor.optimizer", "critic.optimizer"]
        return state_dicts, []
