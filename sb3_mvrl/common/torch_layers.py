"""The multi-view networks that MVRL and MVSAC share: the encoder of the three views and the critics."""

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.nn import functional as F

from sb3_mvrl.common.checks import UnsupportedSpaceError, check_positive_int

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
    Divides each dimension by ``max(1, its root mean square / bound)``: a dimension larger than ``bound`` (a joint
    velocity) is brought down to it, one at or below it (a joint angle) passes unchanged.

    Unlike standardising (VecNormalize, :class:`FutureTargetNorm`) it never amplifies a barely moving dimension,
    and unlike ``symlog`` it leaves small values exactly as they are, so on a task whose observations are
    all small it changes nothing; there is no shift either, so zeros (a window's padding) stay zeros.

    The statistics either run (merged from every training batch) or, with ``fixed``, are fitted once, from the
    replay buffer when training starts (the random-exploration phase of ``learning_starts``), and then kept: the
    inputs that the GRU learns on do not drift as the policy reaches new states.

    The policy builds it with ``bound=2.0, fixed=True`` by default (``history_scale_bound``,
    ``history_scale_fixed``); the defaults here are the running scale of earlier versions.

    :param dim: number of dimensions
    :param bound: the root mean square at and below which a dimension passes unchanged
    :param fixed: the statistics are fitted once (:meth:`fit`) instead of merged from every batch
    """

    def __init__(self, dim: int, bound: float = 1.0, fixed: bool = False):
        super().__init__(dim)
        if not bound > 0:
            raise ValueError(f"The unit scale's bound must be positive, got {bound}: pass history_scale_bound>0.")
        self.bound = float(bound)
        self.fixed = fixed
        # Once fitted, always fitted (the count only grows): read from the device until then, not at every train()
        self._fitted = False

    @property
    def fitted(self) -> bool:
        """
        :return: whether the statistics hold any sample (a fixed scale is then final)
        """
        if not self._fitted:
            self._fitted = bool(self.count.item() > 0)
        return self._fitted

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        # Loaded statistics may hold no sample: read the count again
        super()._load_from_state_dict(*args, **kwargs)
        self._fitted = False

    def fit(self, values: th.Tensor) -> None:
        """
        Fit a fixed scale; the algorithm calls it once, at the first update whose buffer holds a batch (the first
        update when ``learning_starts >= batch_size``), while the scale is not :attr:`fitted`.

        :param values: (n, dim) every observation stored then
        """
        self.update(values)

    def observe(self, values: th.Tensor) -> None:
        """
        Merge a training batch into running statistics (a fixed scale ignores it).

        :param values: (batch, dim)
        """
        if not self.fixed:
            self.update(values)

    def scale(self) -> th.Tensor:
        """
        :return: (dim,) the divisor of each dimension, at least 1: exactly 1 for every dimension at or below the bound
            (and, with a bound of at least 1, for all of them before the first update)
        """
        return th.sqrt(self.mean.square() + self.var).clamp(min=self.bound) / self.bound

    def forward(self, values: th.Tensor) -> th.Tensor:
        """
        :param values: (..., dim)
        :return: the values, each dimension divided by its scale
        """
        return values / self.scale().to(values.dtype)

    def extra_repr(self) -> str:
        return f"dim={self.mean.shape[0]}, bound={self.bound}, fixed={self.fixed}"


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """
    Raise an :class:`UnsupportedSpaceError` (a ``ValueError`` and an ``AssertionError``) that names the fix when the
    spaces do not suit ``MlpMultiViewPolicy``.

    :param observation_space: the env's observation space
    :param action_space: the env's action space
    """
    if not isinstance(action_space, spaces.Box):
        raise UnsupportedSpaceError(
            f"The multi-view policies need a continuous (Box) action space, got {action_space}. "
            "For discrete actions use DQN or QR-DQN."
        )
    if isinstance(observation_space, spaces.Dict):
        raise UnsupportedSpaceError(
            "MlpMultiViewPolicy takes flat vector observations, got a Dict observation space. "
            "Wrap the env in gymnasium.wrappers.FlattenObservation."
        )
    if not isinstance(observation_space, spaces.Box):
        raise UnsupportedSpaceError(f"MlpMultiViewPolicy takes a Box observation space, got {observation_space}.")
    if is_image_space(observation_space, check_channels=False) or len(observation_space.shape) != 1:
        raise UnsupportedSpaceError(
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
      observed dimension divided by max(1, its root mean square / bound) (:class:`UnitScale`, running or fixed after
      exploration): the same large inputs are brought down to the bound, and small ones are read exactly as they are.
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
    :param history_scale: the statistics that the GRU's observations are divided by (:class:`UnitScale`, with its
        bound and its running or fixed mode; None: read as they are); the policy passes one instance to all its
        encoders and their targets, so that they all read the same inputs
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
        check_positive_int(
            history_hidden_size=history_hidden_size,
            history_chunk_size=history_chunk_size,
            present_dim=present_dim,
            future_dim=future_dim,
        )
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
