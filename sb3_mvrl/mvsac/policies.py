"""MVSAC's policy: a squashed Gaussian actor on multi-view features, twin critics and their targets (no actor target)."""

import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_mvrl.common.policies import MultiViewBasePolicy
from sb3_mvrl.common.torch_layers import MultiViewExtractor

# SB3's SAC bounds of the log standard deviation
LOG_STD_MIN = -20
LOG_STD_MAX = 2


class MultiViewGaussianActor(nn.Module):
    """
    SAC's actor on multi-view features: an MLP, then the mean and log standard deviation of a Gaussian whose samples
    are squashed by tanh into [-1, 1] (SB3's ``sac.policies.Actor`` without gSDE).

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
        self.latent_pi = nn.Sequential(*create_mlp(features_dim, -1, net_arch, activation_fn))
        last_dim = net_arch[-1] if len(net_arch) > 0 else features_dim
        self.mu = nn.Linear(last_dim, action_dim)
        self.log_std = nn.Linear(last_dim, action_dim)
        self.action_dist = SquashedDiagGaussianDistribution(action_dim)

    def get_action_dist_params(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param features: the multi-view features
        :return: the mean (before tanh) and the log standard deviation, clipped to SB3's bounds
        """
        latent_pi = self.latent_pi(features)
        return self.mu(latent_pi), th.clamp(self.log_std(latent_pi), LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, features: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """
        :param features: the multi-view features
        :param deterministic: tanh of the mean instead of a sample
        :return: the action in [-1, 1]
        """
        mean_actions, log_std = self.get_action_dist_params(features)
        return self.action_dist.actions_from_params(mean_actions, log_std, deterministic=deterministic)

    def action_log_prob(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param features: the multi-view features
        :return: a sampled action in [-1, 1] (with gradient, by reparametrisation) and its (batch,) log-probability
        """
        mean_actions, log_std = self.get_action_dist_params(features)
        return self.action_dist.log_prob_from_params(mean_actions, log_std)


class MultiViewSACPolicy(MultiViewBasePolicy):
    """
    Policy class (squashed Gaussian actor, twin critics and their targets) for MVSAC. There is no actor target:
    SAC's next actions come from the current actor.

    By default actor and critic share one encoder (``share_features_extractor=True``): the critic loss and the future
    head's auxiliary loss train it, and the actor reads its features detached. This is the opposite of SB3's
    ``SACPolicy``, where only the actor loss trains a shared extractor, and it is what worked for recurrent encoders
    in the literature (pomdp-baselines). With ``share_features_extractor=False`` the actor has its own encoder,
    trained by the actor loss and the auxiliary loss.

    Its options are :class:`~sb3_mvrl.common.policies.MultiViewBasePolicy`'s.
    """

    actor: MultiViewGaussianActor
    actor_class = MultiViewGaussianActor
    _exploration = "its actor explores by sampling its Gaussian"

    def _actor_action(self, features: th.Tensor, deterministic: bool) -> th.Tensor:
        return self.actor(features, deterministic=deterministic)


MlpMultiViewPolicy = MultiViewSACPolicy
