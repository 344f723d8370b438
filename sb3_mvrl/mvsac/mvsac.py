"""MVSAC: SAC's updates on multi-view (history, present, future) features, with a history replay buffer."""

import numbers
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_mvrl.common.buffers import MultiViewReplayBuffer, MultiViewReplayBufferSamples
from sb3_mvrl.common.checks import check_use_sde
from sb3_mvrl.common.off_policy import Losses, MultiViewOffPolicyAlgorithm
from sb3_mvrl.mvsac.policies import MlpMultiViewPolicy, MultiViewGaussianActor, MultiViewSACPolicy

SelfMVSAC = TypeVar("SelfMVSAC", bound="MVSAC")


def initial_ent_coef(ent_coef: Any) -> float | None:
    """
    Read an ``ent_coef`` setting, as SB3's SAC reads it.

    :param ent_coef: ``"auto"`` (learned, from 1), ``"auto_<initial value>"`` (learned, from that value) or a
        non-negative number (fixed)
    :return: the initial value of a learned coefficient, or None for a fixed one
    :raises ValueError: for any other value, with the forms that are accepted
    """
    forms = "'auto', 'auto_<initial value>' (e.g. 'auto_0.1') or a non-negative float"
    if isinstance(ent_coef, str) and not ent_coef.startswith("auto"):
        # A number as text, as SB3's float(ent_coef) reads it (a value from a config file or a command line)
        ent_coef = _as_float(ent_coef)
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return 1.0
        if ent_coef.startswith("auto_"):
            try:
                value = float(ent_coef[len("auto_") :])
            except ValueError:
                value = float("nan")
            if value > 0 and np.isfinite(value):
                return value
            raise ValueError(
                f"ent_coef={ent_coef!r}: the initial value after 'auto_' must be a positive number. Pass {forms}."
            )
        raise ValueError(f"ent_coef must be {forms}, got {ent_coef!r}.")
    if isinstance(ent_coef, bool) or not isinstance(ent_coef, numbers.Real) or not ent_coef >= 0:
        raise ValueError(f"ent_coef must be {forms}, got {ent_coef!r}.")
    return None


def _as_float(text: str) -> float | str:
    """
    :param text: a setting given as text
    :return: its value as a float, or the text itself where it is not a number
    """
    try:
        return float(text)
    except ValueError:
        return text


class MVSAC(MultiViewOffPolicyAlgorithm):
    """
    Multi-view SAC (MVSAC): SAC's updates on MVRL's multi-view policy, for tasks whose observation is not a
    sufficient state.

    The policy acts on MVRL's three views of each step: the last ``history_length`` (observation, action) pairs
    (a GRU), the current observation (an MLP) and a learned prediction of what follows (the future head, with its
    auxiliary loss). The updates are SAC's, as in SB3's ``sac.py``: twin critics with the clipped minimum and the
    entropy term in the target, a squashed Gaussian actor with no target of its own, the entropy coefficient
    ``ent_coef`` learned towards ``target_entropy`` (default ``-dim(A)``) or fixed, and the Polyak update of the
    critics' targets every ``target_update_interval`` gradient steps. Everything else (the replay buffer that rebuilds
    the windows, clustering, ``history_learning_rate``, the ``views=`` ablations and the policy's options) is
    MVRL's, from :class:`~sb3_mvrl.common.off_policy.MultiViewOffPolicyAlgorithm`.

    Which loss trains which parameters (``share_features_extractor=True``, the default):

    - the critic loss and the future head's auxiliary loss train the shared encoder (GRU, present MLP, future head)
      and the Q-networks;
    - the actor loss (``ent_coef * log_prob - min Q``) trains the actor's MLP only: the actor reads the encoder's
      features detached, and its backward pass stops at the actor's parameters, so that the critics' weights get no
      gradient from it;
    - the entropy loss trains ``log_ent_coef`` only.

    This is the opposite of SB3's ``SACPolicy`` with a shared extractor, where only the actor loss trains it; a shared
    recurrent encoder trained by the actor loss did poorly in pomdp-baselines, which then stopped the actor's gradient
    at the encoder. With ``share_features_extractor=False`` the actor has its own encoder, trained by the actor loss
    and the auxiliary loss; the critic's encoder is still trained by the critic and auxiliary losses.

    The target's next actions are sampled by the current actor on the current encoder's features of the next step
    (SAC has no actor target), and valued by the target critics on their own encoder's features.

    :param policy: The policy model to use (``"MlpMultiViewPolicy"`` or a ``MultiViewSACPolicy`` subclass)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate for Adam (actor, critic and entropy coefficient); can be a schedule
    :param history_learning_rate: learning rate of the history encoder (GRU and its LayerNorm), in actor and
        critic; can be a schedule; None: ``learning_rate``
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
    :param action_noise: the action noise type (None for no action noise, the default: SAC explores by sampling)
    :param replay_buffer_class: a ``MultiViewReplayBuffer`` subclass (default: ``MultiViewReplayBuffer``)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: not supported (the buffer already stores each transition once)
    :param n_steps: n-step returns for the critic's target, as SB3's ``n_steps`` (1: the one-step target); the target
        reads the window that ends at step t+n-1 and stops at an episode end, and the future head keeps its one-step
        targets
    :param ent_coef: Entropy regularization coefficient (the inverse of the reward scale in the original SAC paper):
        ``"auto"`` learns it starting from 1, ``"auto_0.1"`` learns it starting from 0.1, a float fixes it
    :param target_update_interval: update the target networks every ``target_update_interval`` gradient steps,
        counted over the whole training (SB3's SAC counts them within each ``train()`` call)
    :param target_entropy: target entropy when learning ``ent_coef`` (``"auto"``: ``-dim(A)``)
    :param use_sde: not supported (gSDE): must be False
    :param sde_sample_freq: gSDE's, not supported: must be -1 (SB3's default)
    :param use_sde_at_warmup: gSDE's, not supported: must be False
    :param history_length: number of past (observation, action) pairs the policy sees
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
        ``views``, ``history_hidden_size``, ``history_unit_scale``, ``share_features_extractor``, ...)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpMultiViewPolicy": MlpMultiViewPolicy}
    policy: MultiViewSACPolicy
    actor: MultiViewGaussianActor
    _loss_names = ("actor_loss", "critic_loss", "future_loss", "ent_coef", "ent_coef_loss")

    def __init__(
        self,
        policy: str | type[MultiViewSACPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        # Keyword-only from here: TD3's and SAC's positional order (buffer_size next) would otherwise fill other options
        *,
        history_learning_rate: float | Schedule | None = None,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[MultiViewReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        history_length: int = 15,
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
        self.use_sde = use_sde
        self.sde_sample_freq = sde_sample_freq
        self.use_sde_at_warmup = use_sde_at_warmup
        self.target_entropy = target_entropy
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef = ent_coef
        self.target_update_interval = target_update_interval
        self.ent_coef_optimizer: th.optim.Adam | None = None

        if _init_setup_model:
            self._setup_model()

    def _check_params(self) -> None:
        super()._check_params()
        check_use_sde(self.use_sde, "MVSAC", MultiViewSACPolicy._exploration)
        # SAC's other gSDE options, accepted at SB3's defaults so that SAC settings carry over
        for option, default in (("sde_sample_freq", -1), ("use_sde_at_warmup", False)):
            if getattr(self, option) != default:
                raise ValueError(
                    f"MVSAC does not support gSDE ({option}={getattr(self, option)!r}): "
                    f"{MultiViewSACPolicy._exploration}. Pass {option}={default!r} (SB3's default) or leave it out."
                )
        initial_ent_coef(self.ent_coef)
        target_entropy = self.target_entropy
        if isinstance(target_entropy, str) and target_entropy != "auto":
            target_entropy = _as_float(target_entropy)
        is_number = isinstance(target_entropy, numbers.Real) and not isinstance(target_entropy, bool)
        if target_entropy != "auto" and not (is_number and np.isfinite(target_entropy)):
            raise ValueError(f"target_entropy must be 'auto' (-dim(A)) or a float, got {target_entropy!r}.")
        if self.target_update_interval < 1:
            raise ValueError(f"target_update_interval must be at least 1, got {self.target_update_interval}.")

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.target_entropy == "auto":
            self.target_entropy = float(-np.prod(self.action_space.shape).astype(np.float32))  # type: ignore[attr-defined]
        else:
            self.target_entropy = float(self.target_entropy)
        init_value = initial_ent_coef(self.ent_coef)
        if init_value is not None:
            # Learned as its log, so that it stays positive
            self.log_ent_coef = th.log(th.ones(1, device=self.device) * init_value).requires_grad_(True)
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))
        else:
            self.ent_coef_tensor = th.tensor(float(self.ent_coef), device=self.device)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        # Polyak pairs, listed once: loading a model copies into these same tensors
        self._online_parameters = list(self.critic.parameters())
        self._target_parameters = list(self.critic_target.parameters())

    def _optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = super()._optimizers()
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        return optimizers

    def _train_step(self, data: MultiViewReplayBufferSamples, losses: Losses) -> None:
        """
        SAC's gradient step on multi-view features: the critics with the future head's auxiliary loss, the entropy
        coefficient and the actor on one sample of the actor's actions, and the Polyak update of the critics' targets
        every ``target_update_interval`` steps. The entropy coefficient of this step is the one before its update, in
        the target and the actor loss alike.

        :param data: the batch
        :param losses: where the detached losses go
        """
        ent_coef = self.ent_coef_tensor if self.log_ent_coef is None else th.exp(self.log_ent_coef.detach())
        losses["ent_coef"].append(ent_coef.detach().reshape(()))
        features, future_targets = self._critic_step(data, self._target_q_values(data, ent_coef), losses)
        actor_features = self._actor_features(data, features)
        # As in SB3's SAC, the entropy coefficient's loss and the actor loss read the same sampled actions
        actions_pi, log_prob = self.actor.action_log_prob(actor_features)
        log_prob = log_prob.reshape(-1, 1)
        self._entropy_step(log_prob, losses)
        self._actor_step(actor_features, self._actor_loss(features, actions_pi, log_prob, ent_coef), future_targets, losses)
        if self._n_updates % self.target_update_interval == 0:
            self._polyak_update()

    def _target_q_values(self, data: MultiViewReplayBufferSamples, ent_coef: th.Tensor) -> th.Tensor:
        """
        SAC's target: the next action sampled by the current actor, the clipped minimum of the target critics, minus
        the entropy term.

        :param data: the batch
        :param ent_coef: the entropy coefficient of this step
        :return: (batch, 1) target Q-values, without gradient
        """
        following, rewards, dones, discounts = self._bootstrap(data)
        with th.no_grad():
            next_features = self.critic_target.features_extractor(*following)
            next_actions, next_log_prob = self.actor.action_log_prob(self.policy.actor_features(*following))
            next_q_values = self._min_target_q(next_features, next_actions) - ent_coef * next_log_prob.reshape(-1, 1)
            return rewards + (1 - dones) * discounts * next_q_values

    def _critic_loss(self, q_values: tuple[th.Tensor, ...], target_q_values: th.Tensor) -> th.Tensor:
        # SAC's: half the sum of the Q-networks' mean squared errors
        return 0.5 * super()._critic_loss(q_values, target_q_values)

    def _entropy_step(self, log_prob: th.Tensor, losses: Losses) -> None:
        """
        One gradient step of the learned entropy coefficient towards ``target_entropy`` (none for a fixed one), as SB3's
        SAC takes it.

        :param log_prob: (batch, 1) log-probabilities of the actor's sampled actions
        :param losses: where the detached losses go
        """
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        losses["ent_coef_loss"].append(ent_coef_loss.detach())
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()

    def _actor_loss(
        self, critic_features: th.Tensor, actions_pi: th.Tensor, log_prob: th.Tensor, ent_coef: th.Tensor
    ) -> th.Tensor:
        """
        SAC's actor loss, ``ent_coef * log_prob - min_i Q_i``.

        :param critic_features: the critic encoder's features, detached
        :param actions_pi: the actor's sampled actions, with gradient
        :param log_prob: (batch, 1) their log-probabilities, with gradient
        :param ent_coef: the entropy coefficient of this step, before its update
        :return: the actor loss
        """
        q_values_pi = th.cat(self.critic(critic_features, actions_pi), dim=1)
        min_qf_pi, _ = th.min(q_values_pi, dim=1, keepdim=True)
        return (ent_coef * log_prob - min_qf_pi).mean()

    def learn(
        self: SelfMVSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "MVSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMVSAC:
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

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, _ = super()._get_torch_save_params()
        if self.ent_coef_optimizer is not None:
            return [*state_dicts, "ent_coef_optimizer"], ["log_ent_coef"]
        return state_dicts, ["ent_coef_tensor"]
