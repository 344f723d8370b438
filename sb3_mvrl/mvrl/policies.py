"""Multi-view actor-critic policy: a history GRU, a present MLP and a predictive future head, fused."""

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_mvrl.common.history import HistoryState, empty_history, push_history, reset_history

VIEWS = ("history", "present", "future")


def make_future_head(input_dim: int, future_dim: int, obs_dim: int, activation_fn: type[nn.Module]) -> nn.Sequential:
    """
    The future head: an embedding of its input and a linear prediction of (next observation, reward) from it.

    :param input_dim: width of the input
    :param future_dim: width of the embedding
    :param obs_dim: dimension of the observation
    :param activation_fn: activation function
    :return: a module mapping (batch, input_dim) to the (batch, obs_dim + 1) prediction
    """
    return nn.Sequential(nn.Linear(input_dim, future_dim), activation_fn(), nn.Linear(future_dim, obs_dim + 1))


def symlog(x: th.Tensor) -> th.Tensor:
    """
    :param x: any tensor
    :return: ``sign(x) * log(1 + abs(x))``: large values compressed, small ones nearly unchanged
    """
    return th.sign(x) * th.log1p(x.abs())


def future_loss(prediction: th.Tensor, next_observations: th.Tensor, rewards: th.Tensor) -> th.Tensor:
    """
    Auxiliary loss of a future head: squared error of the predicted next observation and reward.

    :param prediction: (batch, obs_dim + 1), the next observation then the reward
    :param next_observations: (batch, obs_dim), from :meth:`MultiViewPolicy.future_targets`
    :param rewards: (batch, 1), from :meth:`MultiViewPolicy.future_targets`
    :return: the scalar loss: the observation's mean squared error plus the reward's
    """
    return F.mse_loss(prediction[:, :-1], next_observations.flatten(1)) + F.mse_loss(prediction[:, -1:], rewards)


class RunningMoments(nn.Module):
    """
    Running mean and variance of a batch of vectors, per dimension, kept as buffers (saved and loaded with the
    policy). Every sample weighs alike, whatever the size of its batch, and the statistics never decay, as
    VecNormalize's do.

    :param dim: number of dimensions
    """

    mean: th.Tensor
    var: th.Tensor
    count: th.Tensor

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("var", th.ones(dim))
        # An integer count is exact however long the training, and works on every device
        self.register_buffer("count", th.zeros((), dtype=th.long))

    @th.no_grad()
    def update(self, values: th.Tensor) -> None:
        """
        Merge a batch into the statistics (the parallel form of Welford's algorithm, as SB3's RunningMeanStd,
        which works on numpy arrays: here the statistics stay on the policy's device, with no host copy per step).

        :param values: (batch, dim)
        """
        values = values.flatten(1).to(self.mean.dtype)
        batch_count = values.shape[0]
        batch_mean = values.mean(dim=0)
        batch_var = values.var(dim=0, unbiased=False)
        total = self.count + batch_count
        weight = (batch_count / total).to(self.mean.dtype)
        delta = batch_mean - self.mean
        self.mean.add_(delta * weight)
        # The merged second moment: both parts' moments plus the spread between their means
        self.var.lerp_(batch_var, weight).add_(delta.square() * weight * (1 - weight))
        self.count.copy_(total)


class FutureTargetNorm(RunningMoments):
    """
    Standardises the future head's targets (next observation, reward) by their running statistics.

    Without it the head's loss scales with the observation: on HalfCheetah-v5 the joint velocities have a
    variance near 100, against 0.1 for the joint angles, so the loss on the shared encoder is hundreds of times
    larger when the velocities are observed, and predicting them crowds out what the critic needs
    (docs/design.md). Standardised targets give every task the same loss scale, and the prediction that the
    heads read is at unit scale too.

    :param dim: number of target dimensions (obs_dim + 1)
    :param epsilon: added to the variance before its square root
    :param clip: bound of the standardised targets, so that a dimension that was constant until now cannot
        give a huge loss (VecNormalize's ``clip_obs``)
    """

    def __init__(self, dim: int, epsilon: float = 1e-8, clip: float = 10.0):
        super().__init__(dim)
        self.epsilon = epsilon
        self.clip = clip

    def forward(self, targets: th.Tensor) -> th.Tensor:
        """
        :param targets: (batch, dim)
        :return: the standardised targets, clipped to [-clip, clip]
        """
        standardised = (targets.to(self.mean.dtype) - self.mean) / th.sqrt(self.var + self.epsilon)
        return standardised.clamp(-self.clip, self.clip).to(targets.dtype)


class UnitScale(RunningMoments):
    """
    Divides each dimension by ``max(1, its running root mean square)``: a dimension larger than unit scale
    (a joint velocity) is brought down to it, one at or below unit scale (a joint angle) passes unchanged.

    Unlike standardising (VecNormalize, :class:`FutureTargetNorm`) it never amplifies a barely moving dimension,
    and unlike ``symlog`` it leaves small values exactly as they are, so on a task whose observations are
    all small it changes nothing; there is no shift either, so zeros (a window's padding) stay zeros.

    :param dim: number of dimensions
    """

    def scale(self) -> th.Tensor:
        """
        :return: (dim,) the divisor of each dimension, at least 1 (exactly 1 before the first update)
        """
        return th.sqrt(self.mean.square() + self.var).clamp(min=1.0)

    def forward(self, values: th.Tensor) -> th.Tensor:
        """
        :param values: (..., dim)
        :return: the values, each dimension divided by its scale
        """
        return values / self.scale().to(values.dtype)


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """
    Raise a ``ValueError`` that names the fix when the spaces do not suit ``MlpMultiViewPolicy``.

    :param observation_space: the env's observation space
    :param action_space: the env's action space
    """
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"MVRL needs a continuous (Box) action space, got {action_space}. For discrete actions use DQN or QR-DQN."
        )
    if isinstance(observation_space, spaces.Dict):
        raise ValueError(
            "MlpMultiViewPolicy takes flat vector observations, got a Dict observation space. "
            "Wrap the env in gymnasium.wrappers.FlattenObservation."
        )
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(f"MlpMultiViewPolicy takes a Box observation space, got {observation_space}.")
    if is_image_space(observation_space, check_channels=False) or len(observation_space.shape) != 1:
        raise ValueError(
            f"MlpMultiViewPolicy takes 1-D vector observations, got shape {observation_space.shape}. "
            "Images are not supported; flatten other observations with gymnasium.wrappers.FlattenObservation."
        )


class MultiViewExtractor(nn.Module):
    """
    Fuses the three views of a step into one feature vector.

    - history: a GRU over the window of (observation, action, mask) triples, oldest first; the mask is an
      input channel so that an all-zero observation (a flickering sensor) is not mistaken for padding.
      Padding sits before the first real step, so the final hidden state always comes after the real steps.
      Each GRU step reads ``history_chunk_size`` consecutive triples, concatenated: on the CPU the cost of a
      GRU is set by its number of sequential steps far more than by its width, so a 15-step window read 5
      triples at a time (3 GRU steps) costs under a third as much (docs/design.md). The window is padded at its
      oldest end to a whole number of chunks; a chunk longer than the window reads it in one GRU step.
      With ``history_grad_steps=k`` gradients flow back through the chunks that hold the last k steps only
      (truncated backpropagation through time): the features are the same, the backward pass is cheaper.
      The LayerNorm's gain starts at ``history_gain``: below 1 the history view starts near closed and opens
      as far as the losses find it useful, instead of entering the heads at unit scale however little it carries.
      With ``history_symlog`` the GRU reads the window's observations through ``symlog(x) = sign(x) * log(1 + abs(x))``:
      large inputs (MuJoCo joint velocities reach tens) saturate its gates at initialisation, while symlog
      leaves small ones nearly as they are, with no statistics to keep. With a ``history_scale`` the GRU reads each
      observed dimension divided by max(1, its running root mean square) (:class:`UnitScale`): the same large inputs
      are brought to unit scale, and small ones are read exactly as they are.
    - present: an MLP over the current observation.
    - future (unless ``future_action``, where the critic holds the future head): a head on (history, present)
      that predicts the next observation and the reward, trained by :func:`future_loss`; with
      ``future_features`` the prediction is the last ``obs_dim + 1`` features, otherwise the head only shapes
      the encoder through its loss. With ``future_trains_present=False`` the head reads the present embedding
      detached: its loss trains the history encoder and the head, and the present MLP learns from the
      critic alone, as TD3's first layer does.

    :param observation_space: flat Box observation space
    :param action_space: Box action space
    :param views: the views to use, any of ``("history", "present", "future")``
    :param history_hidden_size: width of the GRU
    :param history_chunk_size: number of consecutive window steps that one GRU step reads
    :param history_grad_steps: number of last window steps that gradients flow through (None: all)
    :param present_dim: output width of the present MLP
    :param future_dim: width of the future embedding
    :param future_action: the future head conditions on the action and lives in the critic, not here
    :param future_features: the future head's prediction is part of the features
    :param future_trains_present: the future head's loss reaches the present MLP (False: the history encoder only)
    :param history_gain: initial gain of the history features' LayerNorm
    :param history_symlog: the GRU reads symlog of the window's observations
    :param history_scale: the statistics that the GRU's observations are divided by (None: read as they are); the
        policy passes one instance to all its encoders and their targets, so that they all read the same inputs
    :param activation_fn: activation function
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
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
        history_scale: UnitScale | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
    ):
        super().__init__()
        self.views = tuple(views)
        unknown = set(self.views) - set(VIEWS)
        if unknown or len(set(self.views)) != len(self.views):
            raise ValueError(f"views must be distinct names among {VIEWS}, got {views}.")
        if history_grad_steps is not None and history_grad_steps < 1:
            raise ValueError(f"history_grad_steps must be None (all steps) or at least 1, got {history_grad_steps}.")
        if history_chunk_size < 1:
            raise ValueError(f"history_chunk_size must be at least 1, got {history_chunk_size}.")
        if history_gain < 0:
            raise ValueError(f"history_gain must be non-negative (0 starts the history view closed), got {history_gain}.")
        if not {"history", "present"} & set(self.views):
            raise ValueError(f"views must contain 'history' or 'present' (the future head predicts from them), got {views}.")
        if "future" not in self.views and (future_action or not future_features or not future_trains_present):
            raise ValueError(
                "future_action, future_features and future_trains_present set up the future head, which the views "
                f"do not include: add 'future' to views (got {views}) or leave them at their defaults."
            )
        for name, on in (("history_symlog", history_symlog), ("history_unit_scale", history_scale is not None)):
            if on and "history" not in self.views:
                raise ValueError(f"{name} transforms the history GRU's input, but views {views} have no 'history'.")
        if history_symlog and history_scale is not None:
            raise ValueError("history_symlog and history_unit_scale are two choices of the GRU's input: pick one.")
        if not future_trains_present and "present" not in self.views:
            raise ValueError(
                f"future_trains_present=False keeps the future loss out of the present MLP, but views {views} have "
                "no 'present': add it or leave future_trains_present at True."
            )
        self.obs_dim = int(np.prod(observation_space.shape))
        action_dim = int(np.prod(action_space.shape))
        features_dim = 0
        if "history" in self.views:
            # The GRU reads the raw triples: a projection layer before it added a fifth to its forward + backward time
            step_dim = self.obs_dim + action_dim + 1
            self.history_gru = nn.GRU(history_chunk_size * step_dim, history_hidden_size, batch_first=True)
            self.history_chunk_size = history_chunk_size
            self.history_grad_steps = history_grad_steps
            self.history_norm = nn.LayerNorm(history_hidden_size)
            nn.init.constant_(self.history_norm.weight, history_gain)
            features_dim += history_hidden_size
        self.history_symlog = history_symlog
        self.history_scale = history_scale
        if "present" in self.views:
            self.present_net = nn.Sequential(nn.Linear(self.obs_dim, present_dim), activation_fn())
            features_dim += present_dim
        self.present_dim = present_dim
        self.future_head: nn.Module | None = None
        self.future_features = future_features
        self.future_trains_present = future_trains_present
        if "future" in self.views and not future_action:
            self.future_head = make_future_head(features_dim, future_dim, self.obs_dim, activation_fn)
            if future_features:
                features_dim += self.obs_dim + 1
        self.features_dim = features_dim

    def encode_views(
        self,
        observations: th.Tensor,
        history_observations: th.Tensor,
        history_actions: th.Tensor,
        history_mask: th.Tensor,
    ) -> dict[str, th.Tensor]:
        """
        The embedding of each view.

        :param observations: (batch, obs_dim)
        :param history_observations: (batch, n, obs_dim)
        :param history_actions: (batch, n, action_dim)
        :param history_mask: (batch, n)
        :return: the ``history`` and ``present`` embeddings that the views in use have, keyed by view name
        """
        embeddings: dict[str, th.Tensor] = {}
        if "history" in self.views:
            window = history_observations.flatten(2)
            if self.history_symlog:
                window = symlog(window)
            elif self.history_scale is not None:
                window = self.history_scale(window)
            steps = th.cat([window, history_actions, history_mask.unsqueeze(-1)], dim=-1)
            chunk = self.history_chunk_size
            if steps.shape[1] % chunk:
                # Zeros before the oldest step are padding, as at an episode start (their mask channel is 0)
                steps = F.pad(steps, (0, 0, (-steps.shape[1]) % chunk, 0))
            chunks = steps.reshape(steps.shape[0], -1, chunk * steps.shape[2])
            grad_chunks = -(-(self.history_grad_steps or steps.shape[1]) // chunk)
            split = chunks.shape[1] - grad_chunks
            hidden = None
            if split > 0 and th.is_grad_enabled():
                with th.no_grad():
                    _, hidden = self.history_gru(chunks[:, :split])
                chunks = chunks[:, split:]
            _, last_hidden = self.history_gru(chunks, hidden)
            embeddings["history"] = self.history_norm(last_hidden[-1])
        if "present" in self.views:
            embeddings["present"] = self.present_net(observations.flatten(1))
        return embeddings

    def encode_observation(self, observations: th.Tensor) -> th.Tensor:
        """
        The present encoding of observations, or the observations themselves without a present view: what
        clustering compares both the current and the stored next observation by.

        :param observations: (batch, obs_dim)
        :return: (batch, dim)
        """
        observations = observations.flatten(1)
        return self.present_net(observations) if "present" in self.views else observations

    def history_parameters(self) -> list[nn.Parameter]:
        """
        :return: the history encoder's parameters (GRU and LayerNorm), the ones ``history_learning_rate`` applies to;
            none without a history view
        """
        if "history" not in self.views:
            return []
        return [*self.history_gru.parameters(), *self.history_norm.parameters()]

    def head_input(self, features: th.Tensor) -> th.Tensor:
        """
        The (history, present) features as a future head reads them: the present part detached when
        ``future_trains_present`` is False, so that the head's loss does not reach the present MLP.

        :param features: (batch, history and present width), the history embedding then the present one
        :return: the same values
        """
        if self.future_trains_present:
            return features
        return th.cat([features[:, : -self.present_dim], features[:, -self.present_dim :].detach()], dim=1)

    def future_prediction(self, features: th.Tensor) -> th.Tensor | None:
        """
        The predicted (next observation, reward), if this encoder has the future head: the last features, or
        the head applied to them when the prediction is not part of the features.

        :param features: output of :meth:`forward`
        :return: (batch, obs_dim + 1), or None
        """
        if self.future_head is None:
            return None
        return features[:, -(self.obs_dim + 1) :] if self.future_features else self.future_head(self.head_input(features))

    def forward(
        self,
        observations: th.Tensor,
        history_observations: th.Tensor,
        history_actions: th.Tensor,
        history_mask: th.Tensor,
    ) -> th.Tensor:
        """
        The fused features: the history and present embeddings, then the future head's prediction if it is here
        and part of the features.

        :param observations: (batch, obs_dim)
        :param history_observations: (batch, n, obs_dim)
        :param history_actions: (batch, n, action_dim)
        :param history_mask: (batch, n)
        :return: (batch, features_dim)
        """
        embeddings = self.encode_views(observations, history_observations, history_actions, history_mask)
        features = th.cat(list(embeddings.values()), dim=-1)
        if self.future_head is not None and self.future_features:
            features = th.cat([features, self.future_head(self.head_input(features))], dim=-1)
        return features


class MultiViewActor(nn.Module):
    """
    Deterministic actor: an MLP with a tanh output over multi-view features.

    :param features_dim: width of the features
    :param action_dim: dimension of the action
    :param net_arch: hidden layer sizes
    :param activation_fn: activation function
    :param features_extractor: its own encoder, or None when it reads the critic's (shared) features
    """

    def __init__(
        self,
        features_dim: int,
        action_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        features_extractor: MultiViewExtractor | None,
    ):
        super().__init__()
        self.features_extractor = features_extractor
        self.mu = nn.Sequential(*create_mlp(features_dim, action_dim, net_arch, activation_fn, squash_output=True))

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: the multi-view features
        :return: the action in [-1, 1]
        """
        return self.mu(features)


class MultiViewCritic(nn.Module):
    """
    Twin (or more) Q-networks over the same multi-view features and the action.

    With ``future_dim`` set, the critic holds an action-aware future head (as TD7's state-action embedding):
    it predicts (next observation, reward) from the features and the action, and the Q-networks read that
    prediction too when the encoder's ``future_features`` says so.

    :param features_extractor: the critic's encoder
    :param action_dim: dimension of the action
    :param net_arch: hidden layer sizes of each Q-network
    :param activation_fn: activation function
    :param n_critics: number of Q-networks
    :param future_dim: width of the action-aware future head's embedding (None: no such head)
    """

    def __init__(
        self,
        features_extractor: MultiViewExtractor,
        action_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        n_critics: int = 2,
        future_dim: int | None = None,
    ):
        super().__init__()
        self.features_extractor = features_extractor
        input_dim = features_extractor.features_dim + action_dim
        self.future_head: nn.Module | None = None
        if future_dim is not None:
            obs_dim = features_extractor.obs_dim
            self.future_head = make_future_head(input_dim, future_dim, obs_dim, activation_fn)
            if features_extractor.future_features:
                input_dim += obs_dim + 1
        self.q_networks = nn.ModuleList(
            [nn.Sequential(*create_mlp(input_dim, 1, net_arch, activation_fn)) for _ in range(n_critics)]
        )

    def _q_input(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        q_input = th.cat([features, actions], dim=1)
        if self.future_head is None:
            return q_input, self.features_extractor.future_prediction(features)
        extractor = self.features_extractor
        # q_input is the head's input unless the present part must be detached: no second concatenation by default
        head_input = q_input if extractor.future_trains_present else th.cat([extractor.head_input(features), actions], dim=1)
        prediction = self.future_head(head_input)
        if self.features_extractor.future_features:
            q_input = th.cat([q_input, prediction], dim=1)
        return q_input, prediction

    def forward(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """
        :param features: the critic encoder's features
        :param actions: (batch, action_dim), scaled to [-1, 1]
        :return: one (batch, 1) Q-value per Q-network
        """
        return self.q_values_and_prediction(features, actions)[0]

    def q_values_and_prediction(
        self, features: th.Tensor, actions: th.Tensor
    ) -> tuple[tuple[th.Tensor, ...], th.Tensor | None]:
        """
        The Q-values and the future prediction they were computed with, in one pass (the training step needs both).

        :param features: the critic encoder's features
        :param actions: (batch, action_dim), scaled to [-1, 1]
        :return: one (batch, 1) Q-value per Q-network, and the (batch, obs_dim + 1) prediction (None without a
            future view)
        """
        q_input, prediction = self._q_input(features, actions)
        return tuple(q_net(q_input) for q_net in self.q_networks), prediction

    def q1_forward(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        Only the first Q-network (for the actor loss, as in TD3).

        :param features: the critic encoder's features
        :param actions: (batch, action_dim), scaled to [-1, 1]
        :return: (batch, 1) Q-values
        """
        return self.q_networks[0](self._q_input(features, actions)[0])

    def future_prediction(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor | None:
        """
        The critic's predicted (next observation, reward): its action-aware head's, else its encoder's.

        :param features: the critic encoder's features
        :param actions: (batch, action_dim)
        :return: (batch, obs_dim + 1), or None without a future view
        """
        return self._q_input(features, actions)[1]


class MultiViewPolicy(BasePolicy):
    """
    Policy class (actor, twin critics and their targets) for MVRL.

    By default actor and critic share one encoder (``share_features_extractor=True``): the critic loss and
    the future head's auxiliary loss train it, and the actor reads its features detached, as in SAC-AE and
    DrQ. This is chosen from measurements on PendulumNoVel-v1 (see docs/design.md): it learns at least as
    well as separate encoders while running one GRU pass less per update. With
    ``share_features_extractor=False`` the actor has its own encoder, trained by the actor loss and the
    auxiliary loss.

    :param observation_space: flat Box observation space
    :param action_space: Box action space
    :param lr_schedule: learning rate schedule
    :param history_length: number of past (observation, action) pairs in a window
    :param net_arch: hidden layer sizes of the actor and critic MLPs, a list or a dict with ``pi`` and ``qf``
    :param activation_fn: activation function
    :param views: the views to use, any of ``("history", "present", "future")``; each ablation is one argument
    :param history_hidden_size: width of the history GRU
    :param history_chunk_size: number of consecutive window steps that one GRU step reads
    :param history_grad_steps: number of last window steps that gradients flow through (None: all)
    :param present_dim: output width of the present MLP
    :param future_dim: width of the future embedding
    :param future_action: the future head conditions on the action: it sits in the critic and predicts
        (next observation, reward) from the critic's features and the action; the actor reads history and
        present features only. False: one action-free head in the encoder, read by actor and critic
    :param future_features: the future head's prediction is an input of the heads (actor and critic, or the
        Q-networks with ``future_action``); False: the head is an auxiliary loss only, that shapes the encoder
    :param future_trains_present: the future head's loss trains the present MLP as well as the history encoder;
        False: the present MLP learns from the critic loss alone
    :param history_gain: initial gain of the history features' LayerNorm (below 1: the history view starts
        near closed)
    :param history_symlog: the history GRU reads ``symlog(x) = sign(x) * log(1 + abs(x))`` of the window's observations,
        so that large observations (joint velocities) do not saturate its gates
    :param history_unit_scale: the history GRU reads each observed dimension divided by max(1, its running root
        mean square over the training batches) (:class:`UnitScale`, saved with the policy): large observations are
        brought to unit scale, small ones are read exactly as they are
    :param normalize_future: the future head predicts its targets standardised by their running mean and
        variance (:class:`FutureTargetNorm`), so that its loss does not scale with the observation
    :param future_symlog: the future head predicts ``symlog`` of the next observation (the reward as it is):
        large targets (joint velocities) are compressed, so that they do not dominate the loss, and small ones
        are nearly unchanged, so that, unlike ``normalize_future``, a barely moving dimension is not amplified
    :param share_features_extractor: whether the actor reads the critic's encoder (see above)
    :param n_critics: number of Q-networks
    :param optimizer_class: the optimizer to use
    :param optimizer_kwargs: additional keyword arguments for the optimizer
    :param normalize_images: unused (kept for SB3 compatibility: images are not supported)
    """

    actor: MultiViewActor
    actor_target: MultiViewActor
    critic: MultiViewCritic
    critic_target: MultiViewCritic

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
        history_unit_scale: bool = False,
        normalize_future: bool = False,
        future_symlog: bool = False,
        share_features_extractor: bool = True,
        n_critics: int = 2,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = False,
    ):
        check_spaces(observation_space, action_space)
        if history_length < 1:
            raise ValueError(f"history_length must be at least 1, got {history_length}.")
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
            net_arch = [256, 256]
        if isinstance(net_arch, list):
            actor_arch, critic_arch = net_arch, net_arch
        else:
            actor_arch, critic_arch = net_arch["pi"], net_arch["qf"]
        self.history_length = history_length
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.views = tuple(views)
        self.history_hidden_size = history_hidden_size
        self.history_chunk_size = history_chunk_size
        self.history_grad_steps = history_grad_steps
        self.present_dim = present_dim
        self.future_dim = future_dim
        self.future_action = future_action
        self.future_features = future_features
        self.future_trains_present = future_trains_present
        self.history_gain = history_gain
        self.history_symlog = history_symlog
        self.history_unit_scale = history_unit_scale
        obs_dim = int(np.prod(observation_space.shape))
        # One instance for every encoder and target: they all read the window through the same statistics
        self.history_scale = UnitScale(obs_dim) if history_unit_scale else None
        self.normalize_future = normalize_future
        self.future_symlog = future_symlog
        self.share_features_extractor = share_features_extractor
        self.n_critics = n_critics
        self.action_dim = int(np.prod(action_space.shape))
        self.extractor_kwargs = dict(
            views=self.views,
            history_hidden_size=history_hidden_size,
            history_chunk_size=history_chunk_size,
            history_grad_steps=history_grad_steps,
            present_dim=present_dim,
            future_dim=future_dim,
            future_action=future_action,
            future_features=future_features,
            future_trains_present=future_trains_present,
            history_gain=history_gain,
            history_symlog=history_symlog,
            history_scale=self.history_scale,
            activation_fn=activation_fn,
        )
        for name, on in (("normalize_future", normalize_future), ("future_symlog", future_symlog)):
            if on and "future" not in self.views:
                raise ValueError(
                    f"{name} transforms the future head's targets, but views {views} have no 'future': "
                    f"add it or leave {name} at False."
                )
        if future_symlog and normalize_future:
            raise ValueError("normalize_future and future_symlog are two choices of the future head's targets: pick one.")
        self.future_norm = FutureTargetNorm(obs_dim + 1) if normalize_future else None
        self._build(lr_schedule, actor_arch, critic_arch)

    def make_extractor(self) -> MultiViewExtractor:
        """
        :return: a new encoder with this policy's settings
        """
        return MultiViewExtractor(self.observation_space, self.action_space, **self.extractor_kwargs)  # type: ignore[arg-type]

    def _build(self, lr_schedule: Schedule, actor_arch: list[int], critic_arch: list[int]) -> None:
        critic_future_dim = self.future_dim if self.future_action and "future" in self.views else None

        def make_critic() -> MultiViewCritic:
            extractor = self.make_extractor()
            return MultiViewCritic(
                extractor, self.action_dim, critic_arch, self.activation_fn, self.n_critics, critic_future_dim
            )

        def make_actor() -> MultiViewActor:
            extractor = None if self.share_features_extractor else self.make_extractor()
            features_dim = self.critic.features_extractor.features_dim
            return MultiViewActor(features_dim, self.action_dim, actor_arch, self.activation_fn, extractor)

        self.critic, self.critic_target = make_critic(), make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.actor, self.actor_target = make_actor(), make_actor()
        self.actor_target.load_state_dict(self.actor.state_dict())
        # Target networks are only updated by polyak averaging
        self.critic_target.train(False)
        self.actor_target.train(False)
        modules = [*self.actor.modules(), *self.critic.modules()]
        plain = all(type(module).train is nn.Module.train for module in modules)
        self._mode_modules: list[nn.Module] | None = modules if plain else None
        self.critic.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.param_groups(self.critic), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self.actor.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.param_groups(self.actor), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    @staticmethod
    def param_groups(module: MultiViewActor | MultiViewCritic) -> list[dict[str, Any]]:
        """
        The optimizer's parameter groups of the actor or a critic: the history encoder's parameters in a group
        named ``"history"`` (MVRL gives it ``history_learning_rate``), every other parameter in the first group.

        :param module: the actor or a critic
        :return: the groups; the history group is left out when the module has no history encoder
        """
        extractor = module.features_extractor
        history = extractor.history_parameters() if extractor is not None else []
        history_ids = {id(p) for p in history}
        others = [p for p in module.parameters() if id(p) not in history_ids]
        return [{"params": others}, *([{"params": history, "name": "history"}] if history else [])]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                history_length=self.history_length,
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                views=self.views,
                history_hidden_size=self.history_hidden_size,
                history_chunk_size=self.history_chunk_size,
                history_grad_steps=self.history_grad_steps,
                present_dim=self.present_dim,
                future_dim=self.future_dim,
                future_action=self.future_action,
                future_features=self.future_features,
                future_trains_present=self.future_trains_present,
                history_gain=self.history_gain,
                history_symlog=self.history_symlog,
                history_unit_scale=self.history_unit_scale,
                normalize_future=self.normalize_future,
                future_symlog=self.future_symlog,
                share_features_extractor=self.share_features_extractor,
                n_critics=self.n_critics,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                lr_schedule=self._dummy_schedule,
            )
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
        :param target: use the target networks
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
        :param deterministic: unused (the actor is deterministic)
        :return: (n_envs, action_dim) tensor in [-1, 1]
        """
        return self._predict(observation, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """Scaled action for observations at the start of an episode (empty history); use :meth:`predict` otherwise."""
        assert isinstance(observation, th.Tensor)
        state = self.initial_state(observation.shape[0])
        return self.scaled_action(observation, state)

    def scaled_action(self, observation: th.Tensor, state: HistoryState) -> th.Tensor:
        """
        The actor's action in [-1, 1].

        :param observation: (n_envs, obs_dim) tensor
        :param state: the windows that end at the previous step
        :return: (n_envs, action_dim) tensor
        """
        # The device once: each read of it walks the module tree
        device = observation.device
        history = [th.as_tensor(array, device=device) for array in state]
        return self.actor(self.actor_features(observation.float(), *history))

    def act(self, observation: th.Tensor, state: HistoryState) -> np.ndarray:
        """
        The actor's actions in [-1, 1] as an array, without gradient: what :meth:`predict` and MVRL's
        training loop both act on.

        :param observation: (n_envs, obs_dim) tensor
        :param state: the windows that end at the previous step
        :return: ``(n_envs, *action_shape)`` array
        """
        # Inference mode, not just no_grad: nothing computed here is ever part of a training graph, and each op is cheaper
        with th.inference_mode():
            return self.scaled_action(observation, state).cpu().numpy().reshape((-1, *self.action_space.shape))  # type: ignore[misc]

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
        :param episode_start: where true, the env's window is cleared before acting
        :param deterministic: unused (the actor is deterministic; exploration noise is added by MVRL)
        :return: the actions and the windows that end at this step
        """
        self.set_training_mode(False)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        assert isinstance(obs_tensor, th.Tensor)
        n_envs = obs_tensor.shape[0]
        history = self.initial_state(n_envs) if state is None else self._check_state(state, n_envs)
        if episode_start is not None:
            if np.size(episode_start) != n_envs:
                raise ValueError(
                    f"episode_start must have one entry per env, shape ({n_envs},), got shape {np.shape(episode_start)}: "
                    "pass the dones of the previous step (all True at the start)."
                )
            history = reset_history(history, episode_start)
        scaled_actions = self.act(obs_tensor, history)
        actions = self.unscale_action(scaled_actions)
        next_state = push_history(history, obs_tensor.cpu().numpy(), scaled_actions)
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
            # with no train() override anywhere, setting the flags directly is the same and cheaper
            for module in self._mode_modules:
                module.__dict__["training"] = mode
        self.training = mode


MlpMultiViewPolicy = MultiViewPolicy
