"""MVRL behaves like an SB3 algorithm: learn, predict with history state, save/load, callbacks, seeding, errors."""

import copy
import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_POLICY, perturb
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl import MVRL, MultiViewReplayBuffer
from sb3_mvrl.common.history import push_history
from sb3_mvrl.mvrl.policies import VIEWS

SMALL = dict(
    learning_starts=50, batch_size=32, buffer_size=2_000, policy_kwargs=dict(net_arch=[32, 32], history_hidden_size=16)
)


def rollout_actions(model: MVRL, seed: int, n_steps: int = 30) -> np.ndarray:
    """Actions of ``model`` over one episode prefix of Pendulum, carrying the history state."""
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=seed)
    state, actions = None, []
    for step in range(n_steps):
        action, state = model.predict(obs, state=state, episode_start=np.array([step == 0]), deterministic=True)
        actions.append(action)
        obs, *_ = env.step(action)
    return np.array(actions)


def test_learn_predict_save_load(tmp_path):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", seed=0, **SMALL)
    model.learn(300)
    assert model.num_timesteps == 300 and model._n_updates > 0
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model")
    np.testing.assert_array_equal(rollout_actions(model, seed=3), rollout_actions(loaded, seed=3))
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name
    assert loaded.history_length == model.history_length == 15
    assert loaded.policy.views == ("history", "present", "future")
    # The loaded model trains on
    loaded.set_env(make_vec_env("Pendulum-v1", n_envs=1))
    loaded.learn(60)
    assert loaded.num_timesteps == 60


def test_plain_load_recreates_an_env_given_by_id(tmp_path):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", seed=0, **SMALL)
    # Moved off the seed's initial weights, which a load (it reseeds) would rebuild even without loading any
    perturb(model.policy)
    model.save(tmp_path / "by_id")
    loaded = MVRL.load(tmp_path / "by_id")
    assert loaded.get_env() is not None and loaded.get_env().num_envs == 1
    # The recreated env is the model's task: the loaded policy acts on it as the saved one does
    env = loaded.get_env()
    env.seed(5)
    first = env.reset()
    action, _ = loaded.predict(first, deterministic=True)
    np.testing.assert_array_equal(action, model.predict(first, deterministic=True)[0])
    assert env.step(action)[0].shape == (1, 3)
    # Built on an env object: nothing is guessed, as in SB3
    MVRL("MlpMultiViewPolicy", gym.make("Pendulum-v1"), **SMALL).save(tmp_path / "by_object")
    assert MVRL.load(tmp_path / "by_object").get_env() is None
    # Re-saved, the loaded model still knows its id
    loaded.save(tmp_path / "again")
    assert MVRL.load(tmp_path / "again").get_env() is not None


def test_plain_load_does_not_bring_back_the_id_env_once_another_env_was_set(tmp_path):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", **SMALL)
    model.set_env(VecNormalize(make_vec_env("Pendulum-v1", n_envs=1)))
    model.save(tmp_path / "set_env")
    assert MVRL.load(tmp_path / "set_env").get_env() is None
    # The same for a model loaded onto an env passed to load
    MVRL("MlpMultiViewPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "by_id")
    MVRL.load(tmp_path / "by_id", env=make_vec_env("Pendulum-v1", n_envs=1)).save(tmp_path / "loaded_on_env")
    assert MVRL.load(tmp_path / "loaded_on_env").get_env() is None


def test_plain_load_warns_and_loads_without_env_when_the_id_cannot_be_made(tmp_path):
    gym.register("PendulumGone-v1", entry_point="gymnasium.envs.classic_control:PendulumEnv", max_episode_steps=200)
    try:
        model = MVRL("MlpMultiViewPolicy", "PendulumGone-v1", **SMALL)
        model.save(tmp_path / "model")
    finally:
        del gym.registry["PendulumGone-v1"]
    with pytest.warns(UserWarning, match="'PendulumGone-v1', which cannot be made here"):
        loaded = MVRL.load(tmp_path / "model")
    assert loaded.get_env() is None
    # It still acts as the saved model does
    obs = np.zeros((1, 3), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_plain_load_seeds_and_resets_the_recreated_env(tmp_path):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", seed=3, **SMALL)
    first = model.get_env().reset()
    model.learn(60)
    model.save(tmp_path / "model")
    # As SB3 seeds an env passed to load: the recreated env starts where the model's own env started
    np.testing.assert_array_equal(MVRL.load(tmp_path / "model").get_env().reset(), first)
    # The saved last observation is another env's: this one is reset before training on, whatever force_reset says
    loaded = MVRL.load(tmp_path / "model", force_reset=False)
    assert loaded._last_obs is None
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == 100


def test_plain_load_warns_and_loads_without_env_when_the_id_now_makes_other_spaces(tmp_path):
    gym.register("PendulumChanged-v1", entry_point="gymnasium.envs.classic_control:PendulumEnv", max_episode_steps=200)
    try:
        model = MVRL("MlpMultiViewPolicy", "PendulumChanged-v1", **SMALL)
        model.save(tmp_path / "model")
        del gym.registry["PendulumChanged-v1"]
        gym.register(
            "PendulumChanged-v1",
            entry_point="gymnasium.envs.classic_control:Continuous_MountainCarEnv",
            max_episode_steps=200,
        )
        with pytest.warns(UserWarning, match=r"'PendulumChanged-v1', which cannot be made here \(ValueError: Observation"):
            loaded = MVRL.load(tmp_path / "model")
    finally:
        del gym.registry["PendulumChanged-v1"]
    assert loaded.get_env() is None
    obs = np.zeros((1, 3), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_load_with_policy_kwargs_in_custom_objects_keeps_the_history_length(tmp_path):
    # SB3 users replace kwargs that cannot be unpickled with custom_objects; theirs hold no history_length
    MVRL("MlpMultiViewPolicy", "Pendulum-v1", history_length=4, **SMALL).save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", custom_objects={"policy_kwargs": SMALL["policy_kwargs"]})
    assert loaded.history_length == loaded.policy.history_length == loaded.replay_buffer.history_length == 4
    assert loaded.policy.initial_state(1).observations.shape == (1, 4, 3)


def test_predict_refuses_the_gymnasium_reset_pair():
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", **SMALL)
    with pytest.raises(ValueError, match=r"tuple \(observation, info\).*Pass the observation alone"):
        model.predict(gym.make("Pendulum-v1").reset(seed=0))


def test_predict_state_is_the_history_window():
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", seed=0, history_length=4, **{**SMALL, "learning_starts": 10})
    model.learn(20)
    obs = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -0.5]], dtype=np.float32)
    action, state = model.predict(obs)
    assert action.shape == (2, 1) and np.all(np.abs(action) <= 2.0)
    assert [a.shape for a in state] == [(2, 4, 3), (2, 4, 1), (2, 4)]
    np.testing.assert_array_equal(state[2], [[0, 0, 0, 1], [0, 0, 0, 1]])
    np.testing.assert_array_equal(state[0][:, -1], obs)
    np.testing.assert_allclose(state[1][:, -1], action / 2.0, rtol=1e-6)
    # The history changes the action; an episode start clears it
    next_action, next_state = model.predict(obs, state=state)
    assert not np.allclose(next_action, action)
    restarted, restarted_state = model.predict(obs, state=next_state, episode_start=np.array([True, False]))
    np.testing.assert_allclose(restarted[0], action[0], rtol=1e-6)
    np.testing.assert_array_equal(restarted_state[2][0], [0, 0, 0, 1])
    np.testing.assert_array_equal(restarted_state[2][1], [0, 1, 1, 1])
    # A single (non-vectorized) observation works too
    single, single_state = model.predict(obs[0])
    assert single.shape == (1,) and single_state[0].shape == (1, 4, 3)
    with pytest.raises(ValueError, match="state must be"):
        model.predict(obs, state=(state[0][:1], state[1][:1], state[2][:1]))


def test_training_windows_are_not_disturbed_by_evaluation():
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", seed=0, **SMALL)
    model.learn(80)
    history = [array.copy() for array in model._history]
    evaluate_policy(model, make_vec_env("Pendulum-v1", n_envs=2, seed=9), n_eval_episodes=2)
    for a, b in zip(history, model._history, strict=True):
        np.testing.assert_array_equal(a, b)


def test_vecenv_vecnormalize_callbacks_tensorboard(tmp_path):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    eval_env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=1), training=False, norm_reward=False)
    eval_callback = EvalCallback(eval_env, eval_freq=50, n_eval_episodes=2, log_path=str(tmp_path / "eval"), verbose=0)
    checkpoint = CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"), name_prefix="mvrl")
    noise = NormalActionNoise(np.zeros(1), 0.2 * np.ones(1))
    model = MVRL(
        "MlpMultiViewPolicy",
        env,
        action_noise=noise,
        train_freq=(2, "step"),
        gradient_steps=3,
        tensorboard_log=str(tmp_path / "tb"),
        seed=0,
        **SMALL,
    )
    model.learn(400, callback=[eval_callback, checkpoint], progress_bar=True)
    assert model.num_timesteps == 400
    # 4 envs, 2 steps per rollout, 3 gradient steps after each rollout once learning started
    assert model._n_updates == 3 * len(range(56, 401, 8))
    np.testing.assert_array_equal(np.load(tmp_path / "eval" / "evaluations.npz")["timesteps"], [200, 400])
    assert sorted(os.listdir(tmp_path / "ckpt")) == ["mvrl_200_steps.zip", "mvrl_400_steps.zip"]
    events = [f for _, _, files in os.walk(tmp_path / "tb") for f in files if f.startswith("events.out")]
    assert events
    assert model.replay_buffer.n_envs == 4 and model.replay_buffer.pos == 100
    # The evaluations ran on the training normalisation (EvalCallback syncs it), two episodes each
    np.testing.assert_array_equal(eval_env.obs_rms.mean, env.obs_rms.mean)
    assert np.load(tmp_path / "eval" / "evaluations.npz")["results"].shape == (2, 2)


def test_default_exploration_noise():
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", **SMALL)
    assert isinstance(model.action_noise, NormalActionNoise)
    np.testing.assert_allclose(model.action_noise._sigma, [0.1])
    assert MVRL("MlpMultiViewPolicy", "Pendulum-v1", exploration_noise=0.0, **SMALL).action_noise is None


def parameters_after_training(seed: int, n_envs: int = 1, **kwargs) -> list[th.Tensor]:
    env = make_vec_env("Pendulum-v1", n_envs=n_envs)
    model = MVRL("MlpMultiViewPolicy", env, seed=seed, device="cpu", **{**SMALL, **kwargs})
    model.learn(200)
    if kwargs.get("cluster_freq"):
        assert model._n_clusterings >= 2
    return [p.detach().clone() for p in model.policy.parameters()]


@pytest.mark.parametrize(
    "n_envs, kwargs", [(1, {}), (2, {}), (2, dict(cluster_freq=60, cluster_sample_ratio=0.5, batch_size_growth=True))]
)
def test_seeding_is_reproducible(n_envs, kwargs):
    first, second, other = (parameters_after_training(seed, n_envs, **kwargs) for seed in (7, 7, 8))
    assert all(th.equal(a, b) for a, b in zip(first, second, strict=True))
    assert not all(th.equal(a, b) for a, b in zip(first, other, strict=True))


@pytest.mark.parametrize("share", [True, False])
@pytest.mark.parametrize("views", [("history", "present", "future"), ("present",), ("history",), ("history", "future")])
def test_views_and_sharing_ablations(views, share):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", seed=0, policy_kwargs=dict(views=views, share_features_extractor=share))
    extractor = model.critic.features_extractor
    assert extractor.views == views
    assert hasattr(extractor, "history_gru") == ("history" in views)
    assert (extractor.future_head is not None) == ("future" in views)
    assert (model.actor.features_extractor is None) == share
    before = [p.detach().clone() for p in model.critic.features_extractor.parameters()]
    model.learning_starts = 40
    model.batch_size = 16
    model.learn(60)
    after = list(model.critic.features_extractor.parameters())
    # The critic's encoder is trained in every configuration (by the critic and future losses only, as
    # test_actor_loss_trains_only_the_actor checks: a changed parameter cannot tell which loss moved it)
    assert any(not th.equal(a, b) for a, b in zip(before, after, strict=True))


class DictObsEnv(gym.Env):
    observation_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,))})
    action_space = spaces.Box(-1, 1, (1,))


class ImageObsEnv(gym.Env):
    observation_space = spaces.Box(0, 255, (32, 32, 3), dtype=np.uint8)
    action_space = spaces.Box(-1, 1, (1,))


@pytest.mark.parametrize(
    "make, kwargs, match",
    [
        (lambda: "CartPole-v1", {}, "continuous \\(Box\\) action space"),
        (DictObsEnv, {}, "FlattenObservation"),
        (ImageObsEnv, {}, "Images are not supported"),
        (lambda: "Pendulum-v1", {"history_length": 0}, "history_length must be at least 1"),
        (lambda: "Pendulum-v1", {"optimize_memory_usage": True}, "optimize_memory_usage=False"),
        (lambda: "Pendulum-v1", {"replay_buffer_class": ReplayBuffer}, "subclass of sb3_mvrl.MultiViewReplayBuffer"),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"views": ("past",)}}, "views must be distinct names"),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"views": ("future",)}}, "must contain 'history' or 'present'"),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"views": VIEWS[:2], "future_action": True}}, "add 'future' to views"),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"views": VIEWS[:2], "future_features": False}}, "add 'future' to views"),
        (
            lambda: "Pendulum-v1",
            {"policy_kwargs": {"views": VIEWS[:2], "future_trains_present": False}},
            "add 'future' to views",
        ),
        (
            lambda: "Pendulum-v1",
            {"policy_kwargs": {"views": ("history", "future"), "future_trains_present": False}},
            "no 'present': add it",
        ),
        (
            lambda: "Pendulum-v1",
            {"policy_kwargs": {"views": VIEWS[:2], "normalize_future": True}},
            "no 'future': add it or leave normalize_future",
        ),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"views": VIEWS[1:], "history_symlog": True}}, "have no 'history'"),
        (
            lambda: "Pendulum-v1",
            {"policy_kwargs": {"views": VIEWS[:2], "future_symlog": True}},
            "no 'future': add it or leave future_symlog",
        ),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"future_symlog": True, "normalize_future": True}}, "pick one"),
        (lambda: "Pendulum-v1", {"policy_kwargs": {"history_length": 3}}, "set it once"),
        (lambda: "Pendulum-v1", {"exploration_noise": -0.1}, "exploration_noise must be non-negative"),
        (lambda: "Pendulum-v1", {"target_policy_noise": -0.2}, "target_policy_noise must be non-negative"),
        (lambda: "Pendulum-v1", {"target_noise_clip": -0.5}, "target_noise_clip must be non-negative"),
        (lambda: "Pendulum-v1", {"future_coef": -1.0}, "future_coef must be non-negative"),
        (lambda: "Pendulum-v1", {"n_clusters": 40_000}, "pass n_clusters <= 32768"),
    ],
)
def test_bad_inputs_raise_at_construction(make, kwargs, match):
    env = make()
    with pytest.raises(ValueError, match=match):
        MVRL("MlpMultiViewPolicy", env, **kwargs)


def test_buffer_subclass_is_accepted():
    class MyBuffer(MultiViewReplayBuffer):
        pass

    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", replay_buffer_class=MyBuffer, history_length=3, **SMALL)
    assert type(model.replay_buffer) is MyBuffer and model.replay_buffer.history_length == 3


def test_push_history_keeps_order():
    state = MVRL("MlpMultiViewPolicy", "Pendulum-v1", history_length=3, **SMALL).policy.initial_state(1)
    for step in range(4):
        state = push_history(state, np.full((1, 3), step), np.full((1, 1), -step))
    np.testing.assert_array_equal(state.observations[0, :, 0], [1, 2, 3])
    np.testing.assert_array_equal(state.actions[0, :, 0], [-1, -2, -3])
    np.testing.assert_array_equal(state.mask, [[1, 1, 1]])


def test_bad_episode_start_and_state_raise():
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", history_length=3, **SMALL)
    obs = np.zeros((2, 3), dtype=np.float32)
    _, state = model.predict(obs)
    # A length-1 episode_start with 2 envs would broadcast and clear both windows
    for episode_start in (np.array([True]), np.array([True, False, False])):
        with pytest.raises(ValueError, match="episode_start must have one entry per env"):
            model.predict(obs, state=state, episode_start=episode_start)
    for mask in ([[0, 0, 0.5], [0, 1, 1]], [[0, 1, 0], [0, 0, 1]]):
        with pytest.raises(ValueError, match="must hold 0.0 \\(padding\\) then 1.0"):
            model.predict(obs, state=(state[0], state[1], np.array(mask, dtype=np.float32)))
    # What predict() returns is accepted, with a per-env episode_start: env 0's window restarts, env 1's goes on
    _, state = model.predict(obs, state=state)
    _, state = model.predict(obs, state=state, episode_start=np.array([True, False]))
    np.testing.assert_array_equal(state[2], [[0, 0, 1], [1, 1, 1]])


def test_forward_and_predict_without_state_act_on_an_empty_history():
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", history_length=3, seed=0, **SMALL)
    model.learn(80)
    policy = model.policy
    obs = np.array([[1.0, 0.0, 0.5], [0.0, -1.0, 2.0]], dtype=np.float32)
    empty = policy.initial_state(2)
    with th.no_grad():
        expected = policy.actor(policy.actor_features(th.as_tensor(obs), *(th.as_tensor(a) for a in empty)))
        th.testing.assert_close(policy(th.as_tensor(obs)), expected, rtol=0, atol=0)
        th.testing.assert_close(policy._predict(th.as_tensor(obs)), expected, rtol=0, atol=0)
    # predict unscales to the action bounds and scale_action maps back: float32 round-off, absolute near 0
    np.testing.assert_allclose(policy.scale_action(model.predict(obs)[0]), expected.numpy(), rtol=1e-6, atol=1e-6)
    # A real history changes the action: the empty one is not ignored by accident
    _, state = model.predict(obs)
    assert not np.allclose(model.predict(obs, state=state)[0], model.predict(obs)[0])


def test_load_with_a_history_length_that_contradicts_the_saved_model_raises(tmp_path):
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", history_length=3, **SMALL)
    model.save(tmp_path / "model")
    with pytest.raises(ValueError, match="load without history_length"):
        MVRL.load(tmp_path / "model", history_length=5)
    with pytest.raises(ValueError, match="load without history_length"):
        MVRL.load(tmp_path / "model", replay_buffer_kwargs={"history_length": 5, "cluster_sample_ratio": 0.15})
    # The saved value itself is accepted
    assert MVRL.load(tmp_path / "model", history_length=3).replay_buffer.history_length == 3


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"policy_delay": 0}, "policy_delay must be at least 1"),
        ({"exploration_noise": -0.1}, "exploration_noise must be non-negative"),
        ({"cluster_freq": 0}, "cluster_freq must be at least 1"),
        ({"cluster_sample_ratio": 1.5}, "cluster_sample_ratio must be in"),
        ({"history_learning_rate": 0.0}, "history_learning_rate must be positive"),
        ({"clustering_kwargs": {"n_init": 0}}, "n_init must be >= 1, got 0"),
    ],
)
def test_load_checks_the_values_it_is_given(tmp_path, kwargs, match):
    # load(**kwargs) sets attributes directly, past the constructor: the same checks must still run, at load
    MVRL("MlpMultiViewPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "model")
    with pytest.raises(ValueError, match=match):
        MVRL.load(tmp_path / "model", **kwargs)


def test_load_applies_the_exploration_noise(tmp_path):
    MVRL("MlpMultiViewPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "default")
    loaded = MVRL.load(tmp_path / "default", exploration_noise=0.3)
    np.testing.assert_allclose(loaded.action_noise._sigma, [0.3])
    assert MVRL.load(tmp_path / "default", exploration_noise=0.0).action_noise is None
    np.testing.assert_allclose(MVRL.load(tmp_path / "default").action_noise._sigma, [0.1])
    # A noise given at construction or at load is kept
    noise = NormalActionNoise(np.zeros(1), 0.7 * np.ones(1))
    MVRL("MlpMultiViewPolicy", "Pendulum-v1", action_noise=noise, **SMALL).save(tmp_path / "given")
    np.testing.assert_allclose(MVRL.load(tmp_path / "given", exploration_noise=0.3).action_noise._sigma, [0.7])
    np.testing.assert_allclose(MVRL.load(tmp_path / "default", action_noise=noise).action_noise._sigma, [0.7])
    # custom_objects as the keyword: a noise replaces the saved one, None means the default
    given = MVRL.load(tmp_path / "default", custom_objects={"action_noise": noise}, exploration_noise=0.3)
    np.testing.assert_allclose(given.action_noise._sigma, [0.7])
    np.testing.assert_allclose(MVRL.load(tmp_path / "given", custom_objects={"action_noise": None}).action_noise._sigma, [0.1])


@pytest.mark.parametrize("n_envs", [1, 2])
def test_a_noise_assigned_after_construction_is_saved_as_it_is(tmp_path, n_envs):
    model = MVRL("MlpMultiViewPolicy", make_vec_env("Pendulum-v1", n_envs=n_envs), **SMALL)
    model.learn(60)  # with two envs, learn() wraps the default noise in a VectorizedActionNoise: still the default
    model.save(tmp_path / "default")
    np.testing.assert_allclose(MVRL.load(tmp_path / "default", exploration_noise=0.3).action_noise._sigma, [0.3])
    # As in TD3: what the user assigned comes back, and the default is not rebuilt over it
    model.action_noise = None
    model.save(tmp_path / "none")
    assert MVRL.load(tmp_path / "none").action_noise is None
    model.action_noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.4 * np.ones(1))
    model.save(tmp_path / "ou")
    loaded = MVRL.load(tmp_path / "ou")
    assert isinstance(loaded.action_noise, OrnsteinUhlenbeckActionNoise)
    np.testing.assert_allclose(loaded.action_noise._sigma, [0.4])


def filled_model(env, **kwargs) -> MVRL:
    """A tiny MVRL whose buffer holds 64 steps of random actions, ready for train() calls."""
    kwargs = {"policy_kwargs": TINY_POLICY, "history_length": 3, "cluster_sample_ratio": 0.0, "seed": 0, **kwargs}
    model = MVRL("MlpMultiViewPolicy", env, learning_starts=10**9, batch_size=16, **kwargs)
    model.learn(64)
    return model


@pytest.mark.parametrize("share", [True, False])
def test_actor_loss_trains_only_the_actor(counting_env_fn, share):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    model = filled_model(env, policy_delay=1, policy_kwargs={**TINY_POLICY, "share_features_extractor": share})
    critic_encoder = list(model.critic.features_extractor.parameters())
    grads = {}

    def record(name, optimizer):
        step = optimizer.step

        def recording_step(*args, **kwargs):
            grads[name] = [None if p.grad is None else p.grad.clone() for p in critic_encoder]
            if not share:
                grads["actor_encoder"] = [p.grad for p in model.actor.features_extractor.parameters()]
            return step(*args, **kwargs)

        optimizer.step = recording_step

    record("critic", model.critic.optimizer)
    record("actor", model.actor.optimizer)
    model.train(gradient_steps=1, batch_size=16)
    # Between the critic step and the actor step, only the actor loss ran backward: the critic's encoder got nothing
    assert any(g is not None and g.abs().sum() > 0 for g in grads["critic"])
    for after_critic, after_actor in zip(grads["critic"], grads["actor"], strict=True):
        assert (after_critic is None and after_actor is None) or th.equal(after_critic, after_actor)
    if not share:
        # The actor's own encoder is what the actor loss trains
        assert all(g is not None for g in grads["actor_encoder"])
        assert any(g.abs().sum() > 0 for g in grads["actor_encoder"])


def test_targets_move_only_by_polyak_every_policy_delay_updates(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    model = filled_model(env, policy_delay=3, tau=0.1)
    targets = [*model.critic_target.parameters(), *model.actor_target.parameters()]
    online = [*model.critic.parameters(), *model.actor.parameters()]
    assert len(targets) == len(online)
    for update in range(1, 7):
        before = [p.detach().clone() for p in targets]
        model.train(gradient_steps=1, batch_size=16)
        if update % 3:
            assert all(th.equal(a, b) for a, b in zip(before, targets, strict=True)), update
        else:
            for old, new, source in zip(before, targets, online, strict=True):
                th.testing.assert_close(new, old + 0.1 * (source.detach() - old))
            assert not all(th.equal(a, b) for a, b in zip(before, targets, strict=True))


@pytest.mark.parametrize(
    "p_terminate, handle_timeout, bootstraps", [(1.0, True, False), (0.0, True, True), (0.0, False, False)]
)
def test_terminations_do_not_bootstrap(counting_env_fn, p_terminate, handle_timeout, bootstraps):
    # One-step episodes: terminated (p_terminate=1) or truncated (max_steps=1)
    env = make_vec_env(lambda: counting_env_fn(p_terminate=p_terminate, max_steps=1), n_envs=1, seed=0)
    model = filled_model(env, replay_buffer_kwargs={"handle_timeout_termination": handle_timeout})
    buffer = model.replay_buffer
    data = buffer.get_samples(np.arange(buffer.pos), np.zeros(buffer.pos, dtype=int))
    np.testing.assert_array_equal(data.dones.numpy(), np.full((buffer.pos, 1), float(not bootstraps)))
    # Target critics that value everything at 1e6: a bootstrapped target is about 1e6, an unbootstrapped one the reward
    model.critic_target.forward = lambda features, actions: (th.full((len(actions), 1), 1e6),) * 2
    model.set_logger(Logger(None, []))
    model.train(gradient_steps=1, batch_size=16)
    critic_loss = model.logger.name_to_value["train/critic_loss"]
    assert (critic_loss > 1e10) == bootstraps, critic_loss


@pytest.mark.parametrize("policy_kwargs", [{}, {"share_features_extractor": False}, {"future_action": True}])
def test_actor_step_updates_the_actor_as_a_full_backward_would_and_leaves_the_critic_alone(
    counting_env_fn, monkeypatch, policy_kwargs
):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    model = filled_model(env, policy_kwargs={**TINY_POLICY, **policy_kwargs})
    data = model.replay_buffer.sample(16)
    losses: dict[str, list[th.Tensor]] = {"actor_loss": [], "critic_loss": [], "future_loss": []}
    features, future_targets = model._critic_step(data, model._target_q_values(data), losses)
    critic_grads = [None if p.grad is None else p.grad.clone() for p in model.critic.parameters()]
    saved = copy.deepcopy((model.policy.state_dict(), model.actor.optimizer.state_dict()))

    def actor_step() -> tuple[list[th.Tensor], list[th.Tensor | None]]:
        """One actor step from the saved state: the actor's new parameters and the critic's gradients after it."""
        model.policy.load_state_dict(saved[0])
        model.actor.optimizer.load_state_dict(saved[1])
        for parameter, grad in zip(model.critic.parameters(), critic_grads, strict=True):
            parameter.grad = None if grad is None else grad.clone()
        # As MVRL's _train_step takes it
        actor_features = model._actor_features(data, features)
        model._actor_step(actor_features, model._actor_loss(features, actor_features), future_targets, losses)
        actor = [p.detach().clone() for p in model.actor.parameters()]
        return actor, [None if p.grad is None else p.grad.clone() for p in model.critic.parameters()]

    # As train() runs it: the backward pass stops at the actor's parameters
    actor, critic_grads_after = actor_step()
    # Against the backward pass over every parameter, as it ran before
    backward = th.Tensor.backward
    monkeypatch.setattr(th.Tensor, "backward", lambda loss, inputs=None: backward(loss))
    full_actor, full_critic_grads_after = actor_step()
    for new, old in zip(actor, full_actor, strict=True):
        th.testing.assert_close(new, old, rtol=0, atol=1e-7)

    def same(a: th.Tensor | None, b: th.Tensor | None) -> bool:
        return (a is None and b is None) or (a is not None and b is not None and th.equal(a, b))

    # The critic's gradients stay the critic step's; the full backward added the actor loss's to them
    assert all(same(a, b) for a, b in zip(critic_grads, critic_grads_after, strict=True))
    assert not all(same(a, b) for a, b in zip(critic_grads, full_critic_grads_after, strict=True))
