"""
The multi-view extractor: how its GRU reads the window (chunks, padding) and where gradients flow; the policies'
extension points (make_critic, make_actor).
"""

import numpy as np
import pytest
import torch as th
from conftest import TINY_POLICY, perturb
from gymnasium import spaces
from torch import nn

from sb3_mvrl import MVRL, MVSAC
from sb3_mvrl.mvrl.policies import MultiViewActor, MultiViewCritic, MultiViewExtractor, MultiViewPolicy
from sb3_mvrl.mvsac.policies import MultiViewGaussianActor, MultiViewSACPolicy

OBS_SPACE = spaces.Box(-1, 1, (3,))
ACTION_SPACE = spaces.Box(-1, 1, (2,))


def make_extractor(**kwargs) -> MultiViewExtractor:
    th.manual_seed(0)
    return MultiViewExtractor(OBS_SPACE, ACTION_SPACE, history_hidden_size=8, present_dim=4, future_dim=4, **kwargs)


def random_window(batch: int, n: int) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    generator = th.Generator().manual_seed(1)
    mask = (th.rand(batch, n, generator=generator) > 0.3).float()
    observations = th.randn(batch, n, 3, generator=generator) * mask[..., None]
    actions = th.rand(batch, n, 2, generator=generator) * mask[..., None]
    return observations, actions, mask


def history_embedding(extractor: MultiViewExtractor, window: tuple[th.Tensor, ...]) -> th.Tensor:
    observations = th.zeros(window[0].shape[0], 3)
    return extractor.encode_views(observations, *window)["history"]


def test_each_gru_step_reads_a_chunk_of_consecutive_steps():
    extractor = make_extractor(history_chunk_size=3)
    window = random_window(4, 6)
    triples = th.cat([window[0], window[1], window[2].unsqueeze(-1)], dim=-1)
    # Steps 0-2 are the first GRU input and steps 3-5 the second, oldest first
    _, hidden = extractor.history_gru(triples.reshape(4, 2, 3 * 6))
    expected = extractor.history_norm(hidden[-1])
    th.testing.assert_close(history_embedding(extractor, window), expected, rtol=0, atol=0)
    assert extractor.history_gru.input_size == 3 * 6


def test_a_partial_chunk_is_padded_at_the_oldest_end():
    extractor = make_extractor(history_chunk_size=3)
    window = random_window(4, 5)
    # One padding step before the oldest one makes the window a whole number of chunks
    padded = tuple(th.cat([th.zeros_like(part[:, :1]), part], dim=1) for part in window)
    th.testing.assert_close(history_embedding(extractor, window), history_embedding(extractor, padded), rtol=0, atol=0)


@pytest.mark.parametrize("chunk, grad_steps, trained_steps", [(1, 2, 2), (3, 2, 3), (3, 4, 6), (2, None, 5)])
def test_truncated_backprop_keeps_features_and_limits_gradients(chunk, grad_steps, trained_steps):
    full = make_extractor(history_chunk_size=chunk)
    truncated = make_extractor(history_chunk_size=chunk, history_grad_steps=grad_steps)
    window = random_window(4, 5)
    th.testing.assert_close(history_embedding(truncated, window), history_embedding(full, window))
    observations = window[0].clone().requires_grad_(True)
    history_embedding(truncated, (observations, *window[1:])).square().sum().backward()
    assert observations.grad is not None
    step_has_gradient = observations.grad.abs().sum(dim=(0, 2)) > 0
    # Gradients reach exactly the whole chunks that hold the last ``grad_steps`` steps
    assert step_has_gradient.tolist() == [step >= 5 - trained_steps for step in range(5)]


def test_chunk_size_is_saved_and_loaded(tmp_path):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", history_length=4, policy_kwargs=dict(history_chunk_size=4), seed=0)
    # Moved off the seed's initial weights, which a load (it reseeds) would rebuild even without loading any
    perturb(model.policy)
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model")
    extractor = loaded.critic.features_extractor
    assert extractor.history_chunk_size == 4 and extractor.history_gru.input_size == 4 * (3 + 1 + 1)
    for original, restored in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(original, restored)


def test_chunk_size_must_be_positive():
    with pytest.raises(ValueError, match="history_chunk_size must be at least 1"):
        MVRL("MlpMultiViewPolicy", "Pendulum-v1", policy_kwargs=dict(history_chunk_size=0))


def test_a_chunk_longer_than_the_window_reads_it_in_one_step():
    extractor = make_extractor(history_chunk_size=5)
    window = random_window(4, 3)
    padded = tuple(th.cat([th.zeros_like(part[:, :2]), part], dim=1) for part in window)
    triples = th.cat([padded[0], padded[1], padded[2].unsqueeze(-1)], dim=-1)
    _, hidden = extractor.history_gru(triples.reshape(4, 1, 5 * 6))
    th.testing.assert_close(history_embedding(extractor, window), extractor.history_norm(hidden[-1]), rtol=0, atol=0)


@pytest.mark.parametrize("share", [True, False])
def test_training_mode_reaches_every_module_and_spares_the_targets(share):
    policy = MVRL("MlpMultiViewPolicy", "Pendulum-v1", policy_kwargs=dict(share_features_extractor=share)).policy
    online = [*policy.actor.modules(), *policy.critic.modules()]
    # The one UnitScale of the history input is shared by the online encoders and their targets, and acts the same in
    # either mode: it follows the online modules
    assert policy.history_scale is not None
    targets = [m for m in (*policy.actor_target.modules(), *policy.critic_target.modules()) if m is not policy.history_scale]
    for mode in (False, True, True, False):
        policy.set_training_mode(mode)
        assert policy.training == mode and all(module.training == mode for module in online)
        assert not any(module.training for module in targets)


def tanh_critic(
    policy: MultiViewPolicy | MultiViewSACPolicy, features_extractor: MultiViewExtractor | None
) -> MultiViewCritic:
    """The default critic with tanh Q-networks: only the activation differs."""
    if features_extractor is None:
        features_extractor = policy.make_extractor()
    return MultiViewCritic(features_extractor, **{**policy.critic_kwargs, "activation_fn": nn.Tanh})


class TanhCriticPolicy(MultiViewPolicy):
    def make_critic(self, features_extractor: MultiViewExtractor | None = None) -> MultiViewCritic:
        return tanh_critic(self, features_extractor)


class TanhCriticSACPolicy(MultiViewSACPolicy):
    def make_critic(self, features_extractor: MultiViewExtractor | None = None) -> MultiViewCritic:
        return tanh_critic(self, features_extractor)


class WideActorPolicy(MultiViewPolicy):
    def make_actor(self, features_extractor: MultiViewExtractor | None = None) -> MultiViewActor:
        if features_extractor is None:
            features_extractor = self.make_actor_extractor()
        features_dim = self.critic.features_extractor.features_dim
        return MultiViewActor(
            features_dim, features_extractor=features_extractor, **{**self.actor_kwargs, "net_arch": [24, 24]}
        )


class WideActorSACPolicy(MultiViewSACPolicy):
    def make_actor(self, features_extractor: MultiViewExtractor | None = None) -> MultiViewGaussianActor:
        if features_extractor is None:
            features_extractor = self.make_actor_extractor()
        features_dim = self.critic.features_extractor.features_dim
        return MultiViewGaussianActor(
            features_dim, features_extractor=features_extractor, **{**self.actor_kwargs, "net_arch": [24, 24]}
        )


def episode_actions(model: MVRL | MVSAC) -> np.ndarray:
    """:return: the model's deterministic actions over one episode of fixed observations, with its windows"""
    observations = np.random.default_rng(0).normal(size=(12, 3)).astype(np.float32)
    state, actions = None, []
    for observation in observations:
        action, state = model.predict(observation, state=state, deterministic=True)
        actions.append(action)
    return np.array(actions)


@pytest.mark.parametrize(
    "algo, policy_class",
    [(MVRL, TanhCriticPolicy), (MVSAC, TanhCriticSACPolicy), (MVRL, WideActorPolicy), (MVSAC, WideActorSACPolicy)],
)
@pytest.mark.parametrize("share", [True, False])
def test_a_policy_that_overrides_make_critic_or_make_actor_trains_saves_and_loads(algo, policy_class, share, tmp_path):
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        policy_kwargs = {**TINY_POLICY, "share_features_extractor": share}
        model = algo(policy_class, "Pendulum-v1", learning_starts=100, batch_size=32, policy_kwargs=policy_kwargs, seed=0)
        model.learn(300)
        policy = model.policy
        critics = [policy.critic, policy.critic_target]
        actors = [policy.actor, *([policy.actor_target] if algo is MVRL else [])]
        if "Tanh" in policy_class.__name__:
            # The critic and its target are both the subclass's, and nothing else changed: the encoders keep ReLU
            for critic in critics:
                activations = {type(module) for net in critic.q_networks for module in net}
                assert nn.Tanh in activations and nn.ReLU not in activations
                assert any(isinstance(module, nn.ReLU) for module in critic.features_extractor.modules())
            for actor in actors:
                assert any(isinstance(module, nn.ReLU) for module in actor.modules())
        else:
            for actor in actors:
                widths = [m.out_features for m in actor.modules() if isinstance(m, nn.Linear) and m.out_features == 24]
                assert len(widths) == 2
            assert all(actor.features_extractor is None for actor in actors) == share
        # The critic's online and target copies start equal and train apart
        assert not th.equal(*(next(iter(critic.q_networks[0].parameters())) for critic in critics))
        actions = episode_actions(model)
        model.save(tmp_path / "model")
        loaded = algo.load(tmp_path / "model", device="cpu")
        assert type(loaded.policy) is policy_class
        np.testing.assert_array_equal(episode_actions(loaded), actions)
        for (name, a), (_, b) in zip(policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
            assert th.equal(a, b), name
    finally:
        th.set_num_threads(threads)
