"""One rule for episode starts and non-finite input in training and predict, n-step returns, SB3's error classes, and
evaluation that leaves training alone."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_mvrl import MVRL, MVSAC, MultiViewReplayBuffer
from sb3_mvrl.common.checks import UnsupportedSpaceError
from sb3_mvrl.common.history import check_episode_start, empty_history, push_history, reset_history

TINY = {"learning_starts": 50, "buffer_size": 1_000, "policy_kwargs": {"net_arch": [16]}, "seed": 1}


class NaNAt(gym.Wrapper):
    """Returns a NaN in one dimension of the observation (or the reward) at step ``k`` of the env's life."""

    def __init__(self, env: gym.Env, k: int, what: str = "observation"):
        super().__init__(env)
        self.k, self.what, self.t = k, what, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        if self.t == self.k:
            if self.what == "observation":
                obs = obs.copy()
                obs[1] = np.nan
            else:
                reward = float("inf")
        return obs, reward, terminated, truncated, info


def test_episode_start_is_boolean_everywhere():
    assert check_episode_start([True, False], 2).tolist() == [True, False]
    assert check_episode_start(np.array([1.0, 0.0]), 2).tolist() == [True, False]
    for bad in ([0.3, 1.0], ["False", "True"]):
        with pytest.raises(ValueError, match="booleans .or numbers that are exactly 0 or 1"):
            check_episode_start(bad, 2)
    with pytest.raises(ValueError, match=r"one entry per env, shape \(2,\)"):
        check_episode_start([True], 2)


def test_clearing_sets_the_empty_window_whatever_it_held():
    state = push_history(empty_history(2, 3, (2,), 1), np.array([[np.nan, 1.0], [2.0, 3.0]]), np.zeros((2, 1)))
    cleared = reset_history(state, np.array([True, False]))
    empty = empty_history(1, 3, (2,), 1)
    for array, fresh, kept in zip(cleared, empty, state, strict=True):
        assert np.array_equal(array[0], fresh[0])
        assert np.array_equal(array[1], kept[1])


@pytest.mark.parametrize("algo_class", [MVRL, MVSAC])
def test_predict_rejects_bad_episode_starts_and_non_finite_observations(algo_class):
    model = algo_class("MlpMultiViewPolicy", "PendulumNoVel-v1", **TINY)
    obs = np.zeros((1, 3), dtype=np.float32)
    _, state = model.predict(obs, episode_start=np.array([True]))
    for bad in (np.array([0.3]), np.array(["False"])):
        with pytest.raises(ValueError, match="e.g. np.array"):
            model.predict(obs, state=state, episode_start=bad)
    with pytest.raises(ValueError, match="pass the dones of the previous step") as error:
        model.predict(obs, state=state, episode_start=np.array([], dtype=bool))
    assert "n_envs=0" not in str(error.value)
    for value in (np.nan, np.inf):
        with pytest.raises(ValueError, match=r"non-finite observation .* env 0, dimensions \[1\].*VecCheckNan"):
            model.predict(np.array([[0.5, value, 0.0]], dtype=np.float32), state=state)


def test_a_cleared_window_acts_as_a_fresh_one_even_after_nan():
    model = MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", allow_non_finite=True, **TINY)
    model.learn(100)
    obs = np.array([[0.3, -0.2, 0.0]], dtype=np.float32)
    fresh, _ = model.predict(obs, episode_start=np.array([True]))
    _, state = model.predict(np.array([[np.nan, 0.1, 0.0]], dtype=np.float32), episode_start=np.array([True]))
    poisoned, state = model.predict(obs, state=state)
    assert np.isnan(poisoned).all() and np.isnan(state[0]).any()
    cleared, _ = model.predict(obs, state=state, episode_start=np.array([True]))
    assert np.array_equal(cleared, fresh)


@pytest.mark.parametrize("what", ["observation", "reward"])
def test_training_stops_before_a_non_finite_value_reaches_the_buffer(tmp_path: Path, what: str):
    k = 80
    env = make_vec_env("PendulumNoVel-v1", n_envs=1, seed=1, wrapper_class=NaNAt, wrapper_kwargs={"k": k, "what": what})
    model = MVRL("MlpMultiViewPolicy", env, **TINY)
    with pytest.raises(ValueError, match=rf"learn\(\) stopped at step {k}: non-finite {what} .*env 0.*VecCheckNan") as error:
        model.learn(200)
    assert f"the {k - 1} transitions stored before it are valid" in str(error.value)
    buffer = model.replay_buffer
    assert buffer.size() == k - 1
    assert np.isfinite(buffer.observations[: k - 1]).all() and np.isfinite(buffer.rewards[: k - 1]).all()
    # What was stored saves, loads, and trains on once the env is fixed
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    assert model.replay_buffer.size() == k - 1
    model.set_env(make_vec_env("PendulumNoVel-v1", n_envs=1, seed=2))
    model.learn(100, reset_num_timesteps=False)
    assert model.replay_buffer.size() == k - 1 + 100
    assert np.isfinite(model.replay_buffer.observations[: model.replay_buffer.size()]).all()


def test_the_opt_out_lets_nan_into_the_buffer():
    env = make_vec_env("PendulumNoVel-v1", n_envs=1, seed=1, wrapper_class=NaNAt, wrapper_kwargs={"k": 10})
    model = MVRL("MlpMultiViewPolicy", env, allow_non_finite=True, **TINY)
    model.learn(40)
    assert np.isnan(model.replay_buffer.observations[:40]).any()
    assert model.policy.allow_non_finite


def test_an_unsupported_action_space_raises_what_sb3_code_catches():
    class Discrete(gym.Env):
        observation_space = spaces.Box(-1, 1, (2,))
        action_space = spaces.Discrete(2)

    with pytest.raises(UnsupportedSpaceError, match="Box"):
        MVRL("MlpMultiViewPolicy", Discrete())
    # SB3 asserts the action space: code written for it catches ours too, and ValueError still does
    for caught in (AssertionError, ValueError):
        with pytest.raises(caught):
            MVRL("MlpMultiViewPolicy", Discrete())


def _buffer_with_an_episode_end(n_steps: int = 3, gamma: float = 0.5) -> MultiViewReplayBuffer:
    """Eight transitions of one env; the episode terminates at transition 3, so transitions 4 to 7 start a new one."""
    buffer = MultiViewReplayBuffer(
        16, spaces.Box(-100, 100, (1,)), spaces.Box(-1, 1, (1,)), "cpu", history_length=2, n_steps=n_steps, gamma=gamma
    )
    for t in range(8):
        done = t == 3
        buffer.add(np.array([[t]]), np.array([[t + 0.5]]), np.array([[t / 10]]), np.array([t + 1.0]), np.array([done]), [{}])
    return buffer


def test_n_step_samples_equal_a_hand_computation():
    buffer = _buffer_with_an_episode_end()
    inds, envs = np.array([0, 2, 3, 4, 6]), np.zeros(5, dtype=int)
    samples = buffer.get_samples(inds, envs)
    # Segments of 3 steps, cut at the episode end (transition 3) and at the newest transition (7)
    assert buffer.n_step_segments(inds, envs).tolist() == [3, 2, 1, 3, 2]
    rewards = np.arange(1.0, 9.0)
    expected_returns = [
        rewards[0] + 0.5 * rewards[1] + 0.25 * rewards[2],
        rewards[2] + 0.5 * rewards[3],
        rewards[3],
        rewards[4] + 0.5 * rewards[5] + 0.25 * rewards[6],
        rewards[6] + 0.5 * rewards[7],
    ]
    np.testing.assert_allclose(samples.returns.numpy().ravel(), expected_returns, rtol=1e-6)
    np.testing.assert_allclose(samples.discounts.numpy().ravel(), [0.125, 0.25, 0.5, 0.125, 0.25])
    last = samples.last
    np.testing.assert_array_equal(last.next_observations.numpy().ravel(), [2.5, 3.5, 3.5, 6.5, 7.5])
    # The episode's end terminates; the segments cut at the newest transition or by n bootstrap
    np.testing.assert_array_equal(last.dones.numpy().ravel(), [0, 1, 1, 0, 0])
    # The window that ends at the segment's last transition t+k: for transition 4 (segment 4..6), steps 5 and 6
    np.testing.assert_array_equal(last.next_history_observations.numpy()[3].ravel(), [5.0, 6.0])
    np.testing.assert_array_equal(last.next_history_mask.numpy()[3], [1.0, 1.0])
    # Transition 2's segment ends at 3: its window holds steps 2 and 3; transition 4 starts an episode, so its own
    # next window holds step 4 only and reaches back into none of the episode before it
    np.testing.assert_array_equal(last.next_history_observations.numpy()[1].ravel(), [2.0, 3.0])
    np.testing.assert_array_equal(samples.next_history_mask.numpy()[3], [0.0, 1.0])
    np.testing.assert_array_equal(samples.next_history_observations.numpy()[3].ravel(), [0.0, 4.0])
    one_step = buffer.get_samples(np.array([4]), np.zeros(1, dtype=int))
    np.testing.assert_array_equal(one_step.history_mask.numpy(), [[0.0, 0.0]])
    # The future head keeps its one-step targets
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), rewards[inds])
    np.testing.assert_array_equal(samples.next_observations.numpy().ravel(), inds + 0.5)


def test_a_one_step_buffer_samples_as_before():
    samples = _buffer_with_an_episode_end(n_steps=1).get_samples(np.array([0, 3]), np.zeros(2, dtype=int))
    assert samples.returns is None and samples.discounts is None and samples.last is None


@pytest.mark.parametrize("algo_class", [MVRL, MVSAC])
def test_the_n_step_target_bootstraps_after_the_segment(algo_class):
    kwargs = {"target_policy_noise": 0.0} if algo_class is MVRL else {}
    model = algo_class("MlpMultiViewPolicy", "PendulumNoVel-v1", n_steps=3, **kwargs, **TINY)
    model.learn(120)
    assert model.replay_buffer.n_steps == 3 and model.replay_buffer.gamma == model.gamma
    th.manual_seed(0)
    data = model.replay_buffer.sample(8)
    inputs, rewards, dones, discounts = model._bootstrap(data)
    assert rewards is data.returns and dones is data.last.dones and discounts is data.discounts
    assert inputs[0] is data.last.next_observations
    if algo_class is MVRL:
        target = model._target_q_values(data)
        with th.no_grad():
            features = model.critic_target.features_extractor(*inputs)
            actor_features = model.policy.actor_features(*inputs, target=True)
            q = model._min_target_q(features, model.actor_target(actor_features).clamp(-1, 1))
        th.testing.assert_close(target, data.returns + (1 - data.last.dones) * data.discounts * q)
    with pytest.raises(ValueError, match="n_steps must be at least 1"):
        algo_class("MlpMultiViewPolicy", "PendulumNoVel-v1", n_steps=0)


@pytest.mark.parametrize("setting", [{"n_steps": 2.0}, {"n_steps": True}, {"n_clusters": 2.5}, {"cluster_freq": 0}])
def test_step_and_cluster_counts_are_positive_ints(setting):
    (name,) = setting
    with pytest.raises(ValueError, match=f"{name} must be at least 1 \\(an int\\)"):
        MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", **setting)


def test_the_buffer_checks_n_steps():
    space = spaces.Box(-1, 1, (2,))
    for n_steps in (0, 1.5):
        with pytest.raises(ValueError, match="n_steps must be at least 1"):
            MultiViewReplayBuffer(100, space, space, n_steps=n_steps)


def test_n_steps_reach_the_buffer_from_the_model_only():
    with pytest.raises(ValueError, match=r"replay_buffer_kwargs\['n_steps'\]=3 differs from n_steps=1"):
        MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", replay_buffer_kwargs={"n_steps": 3})
    model = MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", n_steps=2, gamma=0.9, buffer_size=100)
    assert (model.replay_buffer.n_steps, model.replay_buffer.gamma) == (2, 0.9)
    # A one-step model builds its buffer exactly as before n_steps existed
    assert "n_steps" not in MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", buffer_size=100).replay_buffer_kwargs


@pytest.mark.parametrize("algo_class", [MVRL, MVSAC])
def test_deterministic_evaluation_during_training_leaves_training_unchanged(algo_class, tmp_path: Path):
    # The RL Zoo evaluates every eval_freq steps: the schedule must not move the parameters a run ends with
    from stable_baselines3.common.callbacks import EvalCallback

    def trained(deterministic: bool | None) -> dict[str, th.Tensor]:
        """Trained 200 steps, evaluated at 80 and 160 (after updates start, at 50), or never with None."""
        model = algo_class("MlpMultiViewPolicy", "PendulumNoVel-v1", **TINY)
        if deterministic is None:
            model.learn(200)
        else:
            env = gym.make("PendulumNoVel-v1")
            evaluation = EvalCallback(env, eval_freq=80, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
            evaluation.deterministic = deterministic
            model.learn(200, callback=evaluation)
            assert evaluation.evaluations_timesteps == [80, 160]
        return model.policy.state_dict()

    initial = algo_class("MlpMultiViewPolicy", "PendulumNoVel-v1", **TINY).policy.state_dict()
    with_evaluation, without = trained(True), trained(None)
    assert with_evaluation.keys() == without.keys() == initial.keys()
    assert all(th.equal(with_evaluation[name], without[name]) for name in without)
    assert not all(th.equal(initial[name], without[name]) for name in without), "training did not move the parameters"
    if algo_class is MVSAC:
        # The control: sampled actions draw from the generator that training shares, and so do change it
        sampled = trained(False)
        assert not all(th.equal(sampled[name], without[name]) for name in without)
