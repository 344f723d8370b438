"""MVRL: TD3 on multi-view (history, present, future) features, with a history replay buffer."""

import io
import pathlib
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, VectorizedActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_mvrl.common.buffers import MultiViewReplayBuffer, MultiViewReplayBufferSamples
from sb3_mvrl.common.checks import check_non_negative
from sb3_mvrl.common.deprecation import warn_deprecated
from sb3_mvrl.common.off_policy import Losses, MultiViewOffPolicyAlgorithm
from sb3_mvrl.mvrl.policies import MlpMultiViewPolicy, MultiViewActor, MultiViewPolicy

SelfMVRL = TypeVar("SelfMVRL", bound="MVRL")
# The standard deviation of the exploration noise that action_noise=None stands for
DEFAULT_EXPLORATION_NOISE = 0.1


class MVRL(MultiViewOffPolicyAlgorithm):
    """
    Multi-view reinforcement learning (MVRL) for tasks whose observation is not a sufficient state.

    The policy acts on three views of each step: the last ``history_length`` (observation, action) pairs,
    the current observation, and a learned prediction of what follows (next observation and reward). The
    updates are TD3's: twin critics with clipped double-Q, target policy smoothing, delayed actor and target
    updates; the future head adds an auxiliary loss. Paper: Li, Zhu, Wang, "Multi-view reinforcement learning
    for sequential decision-making with insufficient state information", IJMLC 2024.

    Defaults follow the paper where they make sense: ``history_length=15``, ``tau=0.02``, target policy noise
    0.2 clipped at 0.5, policy delay 2, batch size 256, Gaussian exploration noise of standard deviation 0.1 when no
    ``action_noise`` is given, and one learning rate of 3e-4 for the whole policy. A faster rate for the heads with a
    slower history encoder (``history_learning_rate``) narrows the gap to TD3 on fully observed tasks but costs more on
    partially observed ones (docs/design.md), so it is an option, not the default.

    Unlike SB3's TD3, where ``action_noise=None`` means no noise, ``action_noise=None`` here means the paper's
    exploration: ``NormalActionNoise`` of mean 0 and standard deviation 0.1 on every dimension of the action scaled to
    [-1, 1], drawn anew at each step (for each env: SB3 wraps it in a ``VectorizedActionNoise`` when there are several),
    the noisy action clipped to [-1, 1]. As in SB3 it is added to every action of training, the random ones of the
    ``learning_starts`` steps too, and never in ``predict``; it is rebuilt on ``load``. Any other noise is passed as
    ``action_noise``, e.g.
    ``NormalActionNoise(mean=np.zeros(shape), sigma=0.2 * np.ones(shape))`` with ``shape`` the action space's.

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
    (deprecated: never run) adds the paper's batch growth: ``batch_size * (k + 8) / 8`` after k clusterings, capped at
    4 * ``batch_size``.

    :param policy: The policy model to use (``"MlpMultiViewPolicy"`` or a ``MultiViewPolicy`` subclass)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate for Adam, the same for actor and critic; can be a schedule
    :param history_learning_rate: learning rate of the history encoder (GRU and its LayerNorm), in actor and
        critic; can be a schedule; None: ``learning_rate``. A recurrent encoder often needs a smaller one than
        the MLP heads, or its fast-changing output destabilises them (RESeL, Luo et al. 2024)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts; the
        history input's fixed unit scale (the default) is fitted on them, at the first update (or, with fewer than
        ``batch_size`` of them, at the first update whose buffer holds a batch)
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps, or a tuple like ``(5, "step")``
        or ``(2, "episode")``
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps)
    :param action_noise: the exploration noise; None (the default) means Gaussian noise of standard deviation 0.1
        (``exploration_noise``) on the scaled action, not SB3's no noise (see above)
    :param exploration_noise: deprecated, removed in sb3_mvrl 0.2.0 (pass ``action_noise`` instead): the standard
        deviation of the noise that ``action_noise=None`` stands for (0 turns it off)
    :param replay_buffer_class: a ``MultiViewReplayBuffer`` subclass (default: ``MultiViewReplayBuffer``)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: not supported (the buffer already stores each transition once)
    :param n_steps: n-step returns for the critic's target, as SB3's ``n_steps`` (1: the one-step target); the target
        reads the window that ends at step t+n-1 and stops at an episode end, and the future head keeps its one-step
        targets
    :param history_length: number of past (observation, action) pairs the policy sees
    :param policy_delay: the actor and the targets are updated once every ``policy_delay`` critic updates
    :param target_policy_noise: Standard deviation of Gaussian noise added to target policy (smoothing noise)
    :param target_noise_clip: Limit for absolute value of target policy smoothing noise
    :param future_coef: weight of the future head's auxiliary loss
    :param n_clusters: number of clusters of the multi-view clustering
    :param cluster_freq: environment steps between two clusterings of the replay buffer
    :param cluster_sample_ratio: share of each batch drawn evenly across clusters (0, the default: no clustering;
        0.15: the paper's setting)
    :param batch_size_growth: grow the batch size after each clustering, as in the paper; deprecated (never run),
        removed in sb3_mvrl 0.2.0
    :param clustering_kwargs: keyword arguments for ``MultiViewKMeans`` (``n_init``, ``max_fit_samples``, ...)
    :param stats_window_size: Window size for the rollout logging
    :param allow_non_finite: let NaN and infinite observations, rewards and actions into the windows and the replay
        buffer instead of stopping ``learn()`` and ``predict()`` with an error (for observations that carry NaN on
        purpose); a NaN then stays in each window that holds it until the window is cleared or the step leaves it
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

    def __init__(
        self,
        policy: str | type[MultiViewPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        # Keyword-only from here: TD3's and SAC's positional order (buffer_size next) would otherwise fill other options
        *,
        history_learning_rate: float | Schedule | None = None,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.02,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        exploration_noise: float = DEFAULT_EXPLORATION_NOISE,
        replay_buffer_class: type[MultiViewReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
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
        allow_non_finite: bool = False,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy,
            env,
            learning_rate,
            history_learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            history_length=history_length,
            future_coef=future_coef,
            n_clusters=n_clusters,
            cluster_freq=cluster_freq,
            cluster_sample_ratio=cluster_sample_ratio,
            batch_size_growth=batch_size_growth,
            clustering_kwargs=clustering_kwargs,
            stats_window_size=stats_window_size,
            allow_non_finite=allow_non_finite,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
        )
        self.exploration_noise = exploration_noise
        # The default noise is rebuilt from exploration_noise by _setup_model, on load too (see load)
        self._default_action_noise = action_noise is None
        self.policy_delay = policy_delay
        self.target_noise_clip = target_noise_clip
        self.target_policy_noise = target_policy_noise

        if _init_setup_model:
            self._setup_model()

    def _check_params(self) -> None:
        super()._check_params()
        check_non_negative(
            exploration_noise=self.exploration_noise,
            target_policy_noise=self.target_policy_noise,
            target_noise_clip=self.target_noise_clip,
        )
        if self.exploration_noise != DEFAULT_EXPLORATION_NOISE:
            warn_deprecated(
                "exploration_noise",
                self.exploration_noise,
                "Pass action_noise=NormalActionNoise(mean=np.zeros(shape), sigma=std * np.ones(shape)) instead, with "
                "shape the action space's (std 0: no noise); action_noise=None keeps Gaussian noise of standard "
                "deviation 0.1.",
            )
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be at least 1, got {self.policy_delay}.")

    def _setup_model(self) -> None:
        super()._setup_model()
        if self._default_action_noise:
            assert isinstance(self.action_space, spaces.Box)
            # The action space's own shape, so that the noise adds to (n_envs, *shape) actions of any Box
            shape = self.action_space.shape
            sigma = self.exploration_noise * np.ones(shape)
            self.action_noise = NormalActionNoise(np.zeros(shape), sigma) if self.exploration_noise > 0 else None
            self._built_action_noise = self.action_noise

    def _uses_default_action_noise(self) -> bool:
        """
        :return: whether the model still explores with the noise that ``_setup_model`` built for
            ``action_noise=None``, itself or as ``learn()`` wraps it for several envs, and not one assigned since
        """
        if not self._default_action_noise:
            return False
        noise = self.action_noise
        if isinstance(noise, VectorizedActionNoise):
            noise = noise.base_noise
        # Unset before _setup_model (a model built with _init_setup_model=False)
        return noise is getattr(self, "_built_action_noise", None)

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the model as SB3 does. A noise assigned after construction (``model.action_noise = ...``) is saved and
        loaded as it is, as in TD3; only the default one is rebuilt on load, from ``exploration_noise``.

        :param path: path to the file where the agent should be saved
        :param exclude: names of parameters that should be excluded in addition to the default ones
        :param include: names of parameters that might be excluded but should be included anyway
        """
        self._default_action_noise = self._uses_default_action_noise()
        super().save(path, exclude=exclude, include=include)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.actor_target = self.policy.actor_target
        # Polyak pairs, listed once: loading a model copies into these same tensors
        self._online_parameters = [*self.critic.parameters(), *self.actor.parameters()]
        self._target_parameters = [*self.critic_target.parameters(), *self.actor_target.parameters()]

    def _train_step(self, data: MultiViewReplayBufferSamples, losses: Losses) -> None:
        """
        TD3's gradient step on multi-view features: twin critics and the future head's auxiliary loss every step, the
        actor and the Polyak update of the targets every ``policy_delay`` steps.

        :param data: the batch
        :param losses: where the detached losses go
        """
        features, future_targets = self._critic_step(data, self._target_q_values(data), losses)
        if self._n_updates % self.policy_delay == 0:
            actor_features = self._actor_features(data, features)
            self._actor_step(actor_features, self._actor_loss(features, actor_features), future_targets, losses)
            self._polyak_update()

    def _target_q_values(self, data: MultiViewReplayBufferSamples) -> th.Tensor:
        """
        TD3's target: target policy smoothing and clipped double-Q, on the target encoders' features.

        :param data: the batch
        :return: (batch, 1) target Q-values, without gradient
        """
        following, rewards, dones, discounts = self._bootstrap(data)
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
            next_q_values = self._min_target_q(next_features, next_actions)
            return rewards + (1 - dones) * discounts * next_q_values

    def _actor_loss(self, critic_features: th.Tensor, actor_features: th.Tensor) -> th.Tensor:
        """
        TD3's actor loss: minus the first Q-network's value of the actor's action.

        :param critic_features: the critic encoder's features, detached
        :param actor_features: the features the actor acts on
        :return: the loss
        """
        return -self.critic.q1_forward(critic_features, self.actor(actor_features)).mean()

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
        Load the model from a zip-file, as :meth:`MultiViewOffPolicyAlgorithm.load
        <sb3_mvrl.common.off_policy.MultiViewOffPolicyAlgorithm.load>` does.

        :param path: path to the file (or a file-like) where to load the agent from
        :param env: the new environment to run the loaded model on
        :param device: Device on which the code should run
        :param custom_objects: objects to replace upon loading, as in SB3
        :param print_system_info: print system info from the saved model and the current system
        :param force_reset: force a call to ``reset()`` before training
        :param kwargs: extra arguments to change the model when loading. ``cluster_sample_ratio``, ``action_noise``
            and the deprecated ``exploration_noise`` apply to the loaded model as they would at construction;
            ``history_length``, which
            the saved networks are built for, raises a ``ValueError`` if it differs from the saved one
        :return: the new model
        """
        # A noise passed here, or in custom_objects, replaces the saved one; None means the default, as in the constructor
        for given in (custom_objects or {}, kwargs):
            if "action_noise" in given:
                kwargs["_default_action_noise"] = given["action_noise"] is None
        return super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "actor_target", "_built_action_noise"]
