"""
The policy that MVRL's and MVSAC's policies share: encoders, twin critics and their targets, the windows of
``predict``, the options and the optimizers' parameter groups. Only the actor differs between them.
"""

import inspect
from abc import abstractmethod
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import get_device
from torch import nn

from sb3_mvrl.common import defaults
from sb3_mvrl.common.checks import check_history_length, check_net_arch, check_use_sde
from sb3_mvrl.common.deprecation import warn_deprecated_options
from sb3_mvrl.common.history import (
    HistoryState,
    check_episode_start,
    empty_history,
    non_finite_message,
    push_history,
    reset_history,
)
from sb3_mvrl.common.torch_layers import (
    VIEWS,
    FutureTargetNorm,
    MultiViewCritic,
    MultiViewExtractor,
    UnitScale,
    check_spaces,
    symlog,
)

SelfMultiViewBasePolicy = TypeVar("SelfMultiViewBasePolicy", bound="MultiViewBasePolicy")
# The options that every encoder is built with as they are (besides the activation and the shared history_scale)
EXTRACTOR_OPTIONS = (
    "views",
    "history_hidden_size",
    "history_chunk_size",
    "history_grad_steps",
    "present_dim",
    "future_dim",
    "future_action",
    "future_features",
    "future_trains_present",
    "history_gain",
    "history_symlog",
)
# Every option of the policy, in the constructor's order: each is kept as the attribute of the same name and saved
# with the model (``_get_constructor_parameters``), so that a loaded model is rebuilt with all of them
POLICY_OPTIONS = (
    "history_length",
    "net_arch",
    "activation_fn",
    *EXTRACTOR_OPTIONS,
    "history_unit_scale",
    "history_scale_bound",
    "history_scale_fixed",
    "normalize_future",
    "future_symlog",
    "share_features_extractor",
    "n_critics",
)


class MultiViewBasePolicy(BasePolicy):
    """
    The policy base of the multi-view algorithms: twin (or more) critics on multi-view features, their targets,
    an actor that a subclass builds (:meth:`make_actor`), and ``predict`` with the history windows as ``state``.

    As in SB3's ``TD3Policy`` and ``SACPolicy``, :meth:`make_critic` and :meth:`make_actor` build the networks, the
    targets included: a subclass that overrides one of them replaces the critic or the actor (another activation, other
    Q-networks) without copying the rest. The encoders come from :meth:`make_extractor`.

    The options marked deprecated warn when they are given a value other than their default, and are removed in
    sb3_mvrl 0.2.0 (docs/design.md, "Options: evidence and verdict"); until then they work as before.

    By default actor and critic share one encoder (``share_features_extractor=True``): the algorithm's critic loss
    and the future head's auxiliary loss train it, and the actor reads its features detached. With
    ``share_features_extractor=False`` the actor has its own encoder, trained by the actor loss and the auxiliary
    loss.

    :param observation_space: flat Box observation space
    :param action_space: Box action space
    :param lr_schedule: learning rate schedule
    :param history_length: number of past (observation, action) pairs in a window
    :param net_arch: hidden layer sizes of the actor and critic MLPs, a list or a dict with ``pi`` and ``qf``
    :param activation_fn: activation function
    :param views: the views to use, any of ``("history", "present", "future")``; each ablation is one argument
    :param history_hidden_size: width of the history GRU
    :param history_chunk_size: number of consecutive window steps that one GRU step reads
    :param history_grad_steps: number of last window steps that gradients flow through (None: all); deprecated
    :param present_dim: output width of the present MLP
    :param future_dim: width of the future embedding
    :param future_action: the future head conditions on the action: it sits in the critic and predicts
        (next observation, reward) from the critic's features and the action; the actor reads history and
        present features only. False: one action-free head in the encoder, read by actor and critic; deprecated
    :param future_features: the future head's prediction is an input of the heads (actor and critic, or the
        Q-networks with ``future_action``); False: the head is an auxiliary loss only, that shapes the encoder;
        deprecated
    :param future_trains_present: the future head's loss trains the present MLP as well as the history encoder;
        False: the present MLP learns from the critic loss alone; deprecated
    :param history_gain: initial gain of the history features' LayerNorm (below 1: the history view starts
        near closed); deprecated
    :param history_symlog: the history GRU reads ``symlog(x) = sign(x) * log(1 + abs(x))`` of the window's observations,
        so that large observations (joint velocities) do not saturate its gates; deprecated
    :param history_unit_scale: the history GRU reads each observed dimension divided by max(1, its root mean square
        / ``history_scale_bound``) (:class:`UnitScale`, saved with the policy), the statistics fitted once after
        exploration or running over the training batches (``history_scale_fixed``): large observations (joint
        velocities) are brought down to the bound, small ones are read exactly as they are, so that a task whose
        observations are all small trains as with the raw input, bit for bit. None (the default): on, unless the
        GRU reads ``history_symlog`` or the views have no history; False: the raw observations
    :param history_scale_bound: with the unit scale, the root mean square at and below which a dimension is read as it
        is; a larger one is brought down to it. None: 2.0 (1.0 before the defaults' version 1)
    :param history_scale_fixed: with the unit scale, the statistics are fitted once, from the replay buffer when
        training starts (the ``learning_starts`` random-exploration steps), instead of from every training batch;
        with ``learning_starts`` below ``batch_size``, at the first update whose buffer holds a batch (the
        observations read unscaled until then). None: True (False before the defaults' version 1)
    :param normalize_future: the future head predicts its targets standardised by their running mean and
        variance (:class:`FutureTargetNorm`), so that its loss does not scale with the observation; deprecated
    :param future_symlog: the future head predicts ``symlog`` of the next observation (the reward as it is):
        large targets (joint velocities) are compressed, so that they do not dominate the loss, and small ones
        are nearly unchanged, so that, unlike ``normalize_future``, a barely moving dimension is not amplified;
        deprecated
    :param share_features_extractor: whether the actor reads the critic's encoder (see the algorithm's policy)
    :param n_critics: number of Q-networks
    :param optimizer_class: the optimizer to use
    :param optimizer_kwargs: additional keyword arguments for the optimizer
    :param normalize_images: unused (kept for SB3 compatibility: images are not supported)
    :param use_sde: must be False (kept for SB3 compatibility: SB3's ``SAC`` writes it into the ``policy_kwargs`` it
        is given); True raises a ``ValueError``
    """

    actor: nn.Module
    # The actor that make_actor builds (MVRL's deterministic one, MVSAC's Gaussian one)
    actor_class: type[nn.Module]
    critic: MultiViewCritic
    critic_target: MultiViewCritic
    # How the actor explores, for the error that refuses gSDE
    _exploration: str = "its actor explores without gSDE"
    # Set by the algorithm from its ``allow_non_finite`` (saved with it, not with the policy): predict() then lets
    # NaN and infinities into the windows instead of raising
    allow_non_finite: bool = False

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        history_length: int = 15,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        views: Sequence[str] = VIEWS,
        history_hidden_size: int = 32,
        history_chunk_size: int = 5,
        history_grad_steps: int | None = None,
        present_dim: int = 32,
        future_dim: int = 32,
        future_action: bool = False,
        future_features: bool = True,
        future_trains_present: bool = True,
        history_gain: float = 1.0,
        history_symlog: bool = False,
        history_unit_scale: bool | None = None,
        history_scale_bound: float | None = None,
        history_scale_fixed: bool | None = None,
        normalize_future: bool = False,
        future_symlog: bool = False,
        share_features_extractor: bool = True,
        n_critics: int = 2,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = False,
        use_sde: bool = False,
    ):
        # The options' one home is POLICY_OPTIONS: attributes, encoder arguments and saved parameters all come from it
        options = {name: value for name, value in locals().items() if name in POLICY_OPTIONS}
        check_spaces(observation_space, action_space)
        check_history_length(history_length)
        check_use_sde(use_sde, type(self).__name__, self._exploration)
        signature = inspect.signature(MultiViewBasePolicy.__init__).parameters
        warn_deprecated_options(options, {name: signature[name].default for name in options})
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            # Multi-tensor Adam: the same update in a few kernels instead of a Python loop over tensors (CPU too)
            optimizer_kwargs = {"foreach": True}
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=normalize_images,
        )
        if net_arch is None:
            options["net_arch"] = net_arch = [256, 256]
        actor_arch, critic_arch = check_net_arch(net_arch)
        options["views"] = tuple(views)
        obs_dim = int(np.prod(observation_space.shape))
        # One instance for every encoder and target: they all read the window through the same statistics. Its options
        # are kept resolved, so that the saved parameters rebuild this policy whatever the defaults become
        history_scale = self._make_history_scale(obs_dim, options)
        for name, value in options.items():
            setattr(self, name, value)
        self.history_scale = history_scale
        self.action_dim = int(np.prod(action_space.shape))
        self.extractor_kwargs = {
            **{name: options[name] for name in EXTRACTOR_OPTIONS},
            "history_scale": history_scale,
            "activation_fn": activation_fn,
        }
        for name, on in (("normalize_future", normalize_future), ("future_symlog", future_symlog)):
            if on and "future" not in self.views:
                raise ValueError(
                    f"{name} transforms the future head's targets, but views {views} have no 'future': "
                    f"add it or leave {name} at False."
                )
        if future_symlog and normalize_future:
            raise ValueError("normalize_future and future_symlog are two choices of the future head's targets: pick one.")
        self.future_norm = FutureTargetNorm(obs_dim + 1) if normalize_future else None
        # What make_actor and make_critic build with, as SB3's actor_kwargs and critic_kwargs
        self.actor_kwargs: dict[str, Any] = {
            "action_dim": self.action_dim,
            "net_arch": actor_arch,
            "activation_fn": activation_fn,
        }
        self.critic_kwargs: dict[str, Any] = {
            "action_dim": self.action_dim,
            "net_arch": critic_arch,
            "activation_fn": activation_fn,
            "n_critics": n_critics,
            # The action-aware future head sits in the critic
            "future_dim": future_dim if future_action and "future" in self.views else None,
        }
        self._build(lr_schedule)

    @staticmethod
    def _make_history_scale(obs_dim: int, options: dict[str, Any]) -> UnitScale | None:
        """
        Resolve the unit scale's options in place (None: the default) and build the scale they ask for.

        :param obs_dim: number of observed dimensions
        :param options: the policy's options, ``history_unit_scale``, ``history_scale_bound`` and
            ``history_scale_fixed`` among them
        :return: the scale, or None when the GRU reads the raw observations
        """
        if options["history_unit_scale"] is None:
            # The default reads the window at unit scale wherever the GRU reads it as it is
            options["history_unit_scale"] = "history" in options["views"] and not options["history_symlog"]
        if not options["history_unit_scale"]:
            # 1.0 and False were these options' values while the scale was off by default (saved models name them)
            if options["history_scale_fixed"] or options["history_scale_bound"] not in (None, 1.0):
                raise ValueError(
                    "history_scale_bound and history_scale_fixed set up history_unit_scale, which is off (passed as "
                    "False, or left to the default beside history_symlog or views without 'history'): pass "
                    "history_unit_scale=True or leave them unset."
                )
            return None
        if options["history_scale_bound"] is None:
            options["history_scale_bound"] = 2.0
        if options["history_scale_fixed"] is None:
            options["history_scale_fixed"] = True
        return UnitScale(obs_dim, options["history_scale_bound"], options["history_scale_fixed"])

    def make_extractor(self) -> MultiViewExtractor:
        """
        :return: a new encoder with this policy's settings
        """
        return MultiViewExtractor(self.observation_space, self.action_space, **self.extractor_kwargs)  # type: ignore[arg-type]

    def make_actor_extractor(self) -> MultiViewExtractor | None:
        """
        :return: a new encoder for the actor, or None when it reads the critic's (``share_features_extractor``)
        """
        return None if self.share_features_extractor else self.make_extractor()

    def make_critic(self, features_extractor: MultiViewExtractor | None = None) -> MultiViewCritic:
        """
        A new critic, as SB3's ``TD3Policy.make_critic``: the critic and its target are both made here, so a subclass
        that overrides it replaces both. The algorithms call the critic's ``q_values_and_prediction``, ``q1_forward``
        and ``forward`` and read its ``features_extractor``: a subclass of :class:`MultiViewCritic` keeps them.

        :param features_extractor: its encoder; None: a new one (:meth:`make_extractor`)
        :return: the critic
        """
        if features_extractor is None:
            features_extractor = self.make_extractor()
        return MultiViewCritic(features_extractor, **self.critic_kwargs)

    def make_actor(self, features_extractor: MultiViewExtractor | None = None) -> nn.Module:
        """
        A new actor of the subclass's ``actor_class``, as SB3's ``make_actor``, built after the critics (it reads their
        features' width): the actor and any target of it are each made by it, so a subclass that overrides it replaces
        both.

        :param features_extractor: its own encoder; None: as :meth:`make_actor_extractor` decides (a new one, or none
            when it reads the critic's)
        :return: the actor
        """
        if features_extractor is None:
            features_extractor = self.make_actor_extractor()
        features_dim = self.critic.features_extractor.features_dim
        return self.actor_class(features_dim, features_extractor=features_extractor, **self.actor_kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        # Parameters are created in this order (critic, critic target, actor, actor target): a seed gives the same weights
        self.critic, self.critic_target = self.make_critic(), self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self._build_actor()
        # Target networks are only updated by polyak averaging
        self.critic_target.train(False)
        modules = [*self.actor.modules(), *self.critic.modules()]
        plain = all(type(module).train is nn.Module.train for module in modules)
        self._mode_modules: list[nn.Module] | None = modules if plain else None
        self.critic.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.param_groups(self.critic), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self.actor.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.param_groups(self.actor), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _build_actor(self) -> None:
        """Build ``self.actor`` and any target of it (with :meth:`make_actor`), after the critics."""
        self.actor = self.make_actor()

    @abstractmethod
    def _actor_action(self, features: th.Tensor, deterministic: bool) -> th.Tensor:
        """
        :param features: the features the actor acts on
        :param deterministic: the mode of a stochastic actor instead of a sample
        :return: (n_envs, action_dim) actions in [-1, 1]
        """

    @staticmethod
    def param_groups(module: nn.Module) -> list[dict[str, Any]]:
        """
        The optimizer's parameter groups of the actor or a critic: the history encoder's parameters in a group
        named ``"history"`` (which gets ``history_learning_rate``), every other parameter in the first group.

        :param module: the actor or a critic
        :return: the groups; the history group is left out when the module has no history encoder
        """
        extractor = module.features_extractor
        history = extractor.history_parameters() if extractor is not None else []
        history_ids = {id(p) for p in history}
        others = [p for p in module.parameters() if id(p) not in history_ids]
        return [{"params": others}, *([{"params": history, "name": "history"}] if history else [])]

    @classmethod
    def load(cls: type[SelfMultiViewBasePolicy], path: str, device: th.device | str = "auto") -> SelfMultiViewBasePolicy:
        """
        Load a policy saved by ``save`` (SB3's ``BasePolicy.load``). Its file names every option that existed when it was
        saved, so an option that it lacks came later: it gets the value of before its default changed, the one the
        policy was trained with.

        :param path: the file
        :param device: the device to load it on
        :return: the policy
        """
        device = get_device(device)
        saved = th.load(path, map_location=device, weights_only=False)
        policy = cls(**{**defaults.policy_defaults_before(0), **saved["data"]})
        policy.load_state_dict(saved["state_dict"])
        return policy.to(device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update({name: getattr(self, name) for name in POLICY_OPTIONS})
        data.update(
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            lr_schedule=self._dummy_schedule,
        )
        return data

    def future_targets(
        self, next_observations: th.Tensor, rewards: th.Tensor, update: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        The future head's targets. With ``normalize_future`` they are standardised by the running statistics,
        into which ``train()`` first merges each training batch (``update=True``); with ``future_symlog`` the
        next observation goes through ``symlog``; otherwise they are returned as they are, at no cost to the
        training step.

        :param next_observations: (batch, obs_dim)
        :param rewards: (batch, 1)
        :param update: merge the batch into the statistics first
        :return: the next observation's targets (batch, obs_dim) and the reward's (batch, 1)
        """
        if self.future_symlog:
            return symlog(next_observations), rewards
        if self.future_norm is None:
            return next_observations, rewards
        targets = th.cat([next_observations.flatten(1), rewards], dim=1)
        if update:
            self.future_norm.update(targets)
        standardised = self.future_norm(targets)
        return standardised[:, :-1], standardised[:, -1:]

    def actor_features(self, *inputs: th.Tensor, target: bool = False) -> th.Tensor:
        """
        Features the actor (or its target) acts on.

        :param inputs: ``(observations, history_observations, history_actions, history_mask)``
        :param target: use the target networks (of a policy whose actor has a target)
        :return: the features
        """
        actor, critic = (self.actor_target, self.critic_target) if target else (self.actor, self.critic)
        extractor = critic.features_extractor if actor.features_extractor is None else actor.features_extractor
        return extractor(*inputs)

    def initial_state(self, n_envs: int) -> HistoryState:
        """
        The state at the start of an episode: windows of padding only.

        :param n_envs: number of envs
        :return: the state
        """
        return empty_history(n_envs, self.history_length, self.observation_space.shape, self.action_dim)  # type: ignore[arg-type]

    def forward(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """
        The scaled action at the start of an episode (empty history); use :meth:`predict` to carry windows.

        :param observation: (n_envs, obs_dim) tensor
        :param deterministic: the mode of a stochastic actor instead of a sample (a deterministic actor ignores it)
        :return: (n_envs, action_dim) tensor in [-1, 1]
        """
        return self._predict(observation, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """Scaled action for observations at the start of an episode (empty history); use :meth:`predict` otherwise."""
        assert isinstance(observation, th.Tensor)
        state = self.initial_state(observation.shape[0])
        return self.scaled_action(observation, state, deterministic)

    def scaled_action(self, observation: th.Tensor, state: HistoryState, deterministic: bool = False) -> th.Tensor:
        """
        The actor's action in [-1, 1].

        :param observation: (n_envs, obs_dim) tensor
        :param state: the windows that end at the previous step
        :param deterministic: the mode of a stochastic actor instead of a sample (a deterministic actor ignores it)
        :return: (n_envs, action_dim) tensor
        """
        # The device once: each read of it walks the module tree
        device = observation.device
        history = [th.as_tensor(array, device=device) for array in state]
        return self._actor_action(self.actor_features(observation.float(), *history), deterministic)

    def act(self, observation: th.Tensor, state: HistoryState, deterministic: bool = False) -> np.ndarray:
        """
        The actor's actions in [-1, 1] as an array, without gradient: what :meth:`predict` and the training
        loop both act on.

        :param observation: (n_envs, obs_dim) tensor
        :param state: the windows that end at the previous step
        :param deterministic: the mode of a stochastic actor instead of a sample (a deterministic actor ignores it)
        :return: ``(n_envs, *action_shape)`` array
        """
        # Inference mode, not just no_grad: nothing computed here is ever part of a training graph, and each op is cheaper
        with th.inference_mode():
            return self.scaled_action(observation, state, deterministic).cpu().numpy().reshape((-1, *self.action_space.shape))  # type: ignore[misc]

    def _check_state(self, state: tuple[np.ndarray, ...], n_envs: int) -> HistoryState:
        n, obs_shape = self.history_length, self.observation_space.shape
        shapes = ((n_envs, n, *obs_shape), (n_envs, n, self.action_dim), (n_envs, n))  # type: ignore[misc]
        if len(state) != 3 or any(np.shape(a) != shape for a, shape in zip(state, shapes, strict=False)):
            raise ValueError(
                f"state must be (history_observations, history_actions, history_mask) with shapes {shapes}, "
                f"got {tuple(np.shape(a) for a in state)}. Pass state=None at the start of an episode and then the "
                "state that predict() returned."
            )
        history = HistoryState(*(np.asarray(a, dtype=np.float32) for a in state))
        mask = history.mask
        # Windows are padding then real steps, oldest first: anything else is not a state predict() returned
        if not np.isin(mask, (0.0, 1.0)).all() or (np.diff(mask, axis=1) < 0).any():
            raise ValueError(
                "state[2] (history_mask) must hold 0.0 (padding) then 1.0 (real steps) in each row, oldest first, "
                f"got {mask.tolist()}. Pass state=None at the start of an episode and then the state that predict() "
                "returned."
            )
        return history

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, HistoryState]:
        """
        Get the action from an observation and the history windows.

        :param observation: the observation, with or without a leading n_envs dimension
        :param state: ``(history_observations, history_actions, history_mask)`` with a leading n_envs
            dimension, as returned by the previous call; None means the start of an episode
        :param episode_start: one boolean per env (bools, or numbers exactly 0 or 1): where true, the env's window is
            cleared (set to its empty state) before acting
        :param deterministic: the mode of a stochastic actor (MVSAC's) instead of a sample; MVRL's actor is
            deterministic either way (its exploration noise is added in training only)
        :return: the actions and the windows that end at this step
        """
        self.set_training_mode(False)
        # SB3's check, which this override would otherwise skip: the (obs, info) pair of a Gymnasium env's reset()
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "predict() got a tuple (observation, info) instead of an observation: a Gymnasium env's reset() returns "
                "both (obs, info = env.reset()), a VecEnv's returns the observation only (obs = vec_env.reset()). "
                "Pass the observation alone."
            )
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        assert isinstance(obs_tensor, th.Tensor)
        n_envs = obs_tensor.shape[0]
        history = self.initial_state(n_envs) if state is None else self._check_state(state, n_envs)
        if episode_start is not None:
            history = reset_history(history, check_episode_start(episode_start, n_envs))
        observations = obs_tensor.cpu().numpy()
        problem = None if self.allow_non_finite else non_finite_message(observations)
        if problem is not None:
            raise ValueError(
                f"predict() got a {problem}: one bad value would spread over the next {self.history_length} steps of "
                "the window. Fix the sensor or the wrapper that produces it (SB3's VecCheckNan finds where), or build "
                "the model with allow_non_finite=True if NaN are meant."
            )
        scaled_actions = self.act(obs_tensor, history, deterministic)
        actions = self.unscale_action(scaled_actions)
        next_state = push_history(history, observations, scaled_actions)
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, next_state

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the actor and critic in training or evaluation mode (targets stay in evaluation mode).

        :param mode: training mode when True
        """
        if self._mode_modules is None:
            self.actor.train(mode)
            self.critic.train(mode)
        else:
            # SB3's loop switches modes twice per env step, and nn.Module.train walks the module tree each time:
            # with no train() override anywhere, setting each module's flag from a flat list is the same and cheaper
            for module in self._mode_modules:
                module.training = mode
        self.training = mode
