"""MVRL's policy: a deterministic actor on multi-view features, twin critics, and the targets of both."""

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_mvrl.common.policies import EXTRACTOR_OPTIONS, POLICY_OPTIONS, MultiViewBasePolicy
from sb3_mvrl.common.torch_layers import (
    VIEWS,
    FutureTargetNorm,
    MultiViewCritic,
    MultiViewExtractor,
    RunningMoments,
    UnitScale,
    check_spaces,
    future_loss,
    make_future_head,
    symlog,
)

__all__ = [
    "EXTRACTOR_OPTIONS",
    "POLICY_OPTIONS",
    "VIEWS",
    "FutureTargetNorm",
    "MlpMultiViewPolicy",
    "MultiViewActor",
    "MultiViewCritic",
    "MultiViewExtractor",
    "MultiViewPolicy",
    "RunningMoments",
    "UnitScale",
    "check_spaces",
    "future_loss",
    "make_future_head",
    "symlog",
]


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


class MultiViewPolicy(MultiViewBasePolicy):
    """
    Policy class (actor, twin critics and their targets) for MVRL.

    By default actor and critic share one encoder (``share_features_extractor=True``): the critic loss and
    the future head's auxiliary loss train it, and the actor reads its features detached, as in SAC-AE and
    DrQ. This is chosen from measurements on PendulumNoVel-v1 (see docs/design.md): it learns at least as
    well as separate encoders while running one GRU pass less per update. With
    ``share_features_extractor=False`` the actor has its own encoder, trained by the actor loss and the
    auxiliary loss.

    Its options are :class:`~sb3_mvrl.common.policies.MultiViewBasePolicy`'s.
    """

    actor: MultiViewActor
    actor_target: MultiViewActor
    actor_class = MultiViewActor
    _exploration = "its actor is deterministic and explores with action noise"

    def _build_actor(self) -> None:
        self.actor, self.actor_target = self.make_actor(), self.make_actor()
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.train(False)

    def _actor_action(self, features: th.Tensor, deterministic: bool) -> th.Tensor:
        # Deterministic either way: MVRL explores with action noise
        return self.actor(features)


MlpMultiViewPolicy = MultiViewPolicy
