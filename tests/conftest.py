"""Small environments whose observations say which episode and step they come from, and what they returned."""

from typing import NamedTuple

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

# The smallest MVRL policy: for tests of the buffer, sampling and the API, not of learning
TINY_POLICY = dict(net_arch=[16], history_hidden_size=8, present_dim=8, future_dim=8)


class Step(NamedTuple):
    """One step of an env as it happened: what the agent saw and did, and what the env returned."""

    observation: np.ndarray
    action: np.ndarray
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool


class CountingEnv(gym.Env):
    """
    Observation ``[episode_id, step, noise]``: episode ids are unique across all instances, so a window entry
    can be traced back to the episode and step it came from. Episodes terminate at random (probability
    ``p_terminate`` per step); ``max_steps`` truncates them. ``log`` records every step, independently of
    any replay buffer.
    """

    next_episode_id = 0

    def __init__(self, p_terminate: float = 0.1, max_steps: int = 12):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
        self.p_terminate = p_terminate
        self.max_steps = max_steps
        self.log: list[Step] = []

    def _obs(self) -> np.ndarray:
        return np.array([self.episode_id, self.t, self.np_random.normal()], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        CountingEnv.next_episode_id += 1
        self.episode_id, self.t = CountingEnv.next_episode_id, 0
        self.last_obs = self._obs()
        return self.last_obs, {}

    def step(self, action):
        self.t += 1
        terminated = bool(self.np_random.random() < self.p_terminate)
        truncated = self.t >= self.max_steps and not terminated
        obs, reward = self._obs(), float(np.sum(action))
        self.log.append(Step(self.last_obs, np.array(action, dtype=np.float32), reward, obs, terminated, truncated))
        self.last_obs = obs
        return obs, reward, terminated, truncated, {}


@pytest.fixture
def counting_env_fn():
    return CountingEnv


class ExpectedSample(NamedTuple):
    """What the buffer must return for one transition, from the env's log (actions scaled to [-1, 1])."""

    history_observations: np.ndarray
    history_actions: np.ndarray
    history_mask: np.ndarray
    next_history_observations: np.ndarray
    next_history_actions: np.ndarray
    next_history_mask: np.ndarray
    next_observation: np.ndarray
    reward: float
    terminated: bool
    truncated: bool


def window(log: list[Step], newest: int, step: int, first_stored: int, history_length: int) -> tuple[np.ndarray, ...]:
    """
    The (observations, scaled actions, mask) of the ``history_length`` steps of ``log`` that end at index ``newest``,
    oldest first: a step k back is real iff it is of the same episode (k <= ``step``, the step of ``newest`` in its
    episode) and still stored (index >= ``first_stored``).
    """
    observations = np.zeros((history_length, 3), dtype=np.float32)
    actions = np.zeros((history_length, 2), dtype=np.float32)
    mask = np.zeros(history_length, dtype=np.float32)
    for i, back in enumerate(range(history_length - 1, -1, -1)):
        if back <= step and newest - back >= first_stored:
            observations[i], actions[i], mask[i] = log[newest - back].observation, log[newest - back].action / 2, 1.0
    return observations, actions, mask


def expected_samples(logs: list[list[Step]], size: int, history_length: int) -> dict[tuple[float, float], ExpectedSample]:
    """
    The transitions that a replay buffer of ``size`` slots per env must still hold after storing every step of
    ``logs`` (one list per env column, in order), keyed by ``(episode_id, step)``, with their windows.

    A step k back from a transition is in its window iff it is of the same episode (k <= its step in the
    episode) and still stored (the buffer keeps the last ``size`` steps of each column). CountingEnv's actions
    lie in [-2, 2]: the buffer stores them halved.

    :param logs: the ``log`` of the env behind each column, concatenated where envs were replaced
    :param size: slots per env column
    :param history_length: window length
    :return: the expected sample of every stored transition
    """
    expected = {}
    for log in logs:
        first_stored = max(0, len(log) - size)
        for g in range(first_stored, len(log)):
            step = int(log[g].observation[1])
            # The windows that end one step before g (history) and at g (next history)
            history, next_history = (window(log, g - newest, step - newest, first_stored, history_length) for newest in (1, 0))
            entry = log[g]
            key = (float(entry.observation[0]), float(entry.observation[1]))
            assert key not in expected
            expected[key] = ExpectedSample(
                *history, *next_history, entry.next_observation, entry.reward, entry.terminated, entry.truncated
            )
    return expected


def assert_buffer_matches_logs(buffer, logs: list[list[Step]], env=None) -> int:
    """
    Compare every stored transition of ``buffer`` (a MultiViewReplayBuffer) with the envs' logs: the set of
    stored transitions, their windows, next windows, next observations, rewards and dones.

    :param buffer: the buffer
    :param logs: one log per env column
    :param env: the VecNormalize the buffer normalises with, if any
    :return: the number of transitions compared
    """
    expected = expected_samples(logs, buffer.buffer_size, buffer.history_length)
    slots = np.repeat(np.arange(buffer.size()), buffer.n_envs)
    envs = np.tile(np.arange(buffer.n_envs), buffer.size())
    samples = buffer.get_samples(slots, envs, env=env)
    raw = buffer.observations[slots, envs]
    keys = [(float(o[0]), float(o[1])) for o in raw]
    assert sorted(keys) == sorted(expected), "the buffer holds other transitions than the last ones of each env"

    def norm_obs(x):
        return x if env is None else env.normalize_obs(x)

    for i, key in enumerate(keys):
        truth = expected[key]
        for name in ("history", "next_history"):
            mask = getattr(truth, f"{name}_mask")
            np.testing.assert_array_equal(getattr(samples, f"{name}_mask")[i].numpy(), mask, err_msg=f"{name} {key}")
            observations = norm_obs(getattr(truth, f"{name}_observations")) * mask[:, None]
            np.testing.assert_allclose(
                getattr(samples, f"{name}_observations")[i].numpy(),
                observations,
                rtol=1e-5,
                atol=1e-6,
                err_msg=f"{name} {key}",
            )
            np.testing.assert_allclose(
                getattr(samples, f"{name}_actions")[i].numpy(), getattr(truth, f"{name}_actions"), atol=1e-6, err_msg=key
            )
        np.testing.assert_allclose(
            samples.next_observations[i].numpy(), norm_obs(truth.next_observation), rtol=1e-5, atol=1e-6
        )
        reward = truth.reward if env is None else env.normalize_reward(np.array([truth.reward]))[0]
        np.testing.assert_allclose(samples.rewards[i].item(), reward, rtol=1e-5, atol=1e-5)
        done = truth.terminated or (truth.truncated and not buffer.handle_timeout_termination)
        assert samples.dones[i].item() == float(done), key
    return len(keys)


def env_logs(vec_env) -> list[list[Step]]:
    """The log of the CountingEnv behind each column of a DummyVecEnv (possibly inside VecNormalize)."""
    return [list(env.unwrapped.log) for env in vec_env.unwrapped.envs]


def perturb(module: th.nn.Module) -> None:
    """Move every parameter off its initial value, so that a comparison after a load cannot pass on reseeding alone."""
    generator = th.Generator().manual_seed(12345)
    with th.no_grad():
        for parameter in module.parameters():
            parameter.add_(0.01 * th.randn(parameter.shape, generator=generator, dtype=parameter.dtype))


# The settings of an RL Zoo entry that reach the model as attributes of the same name
ZOO_MODEL_SETTINGS = ("learning_starts", "gamma", "batch_size", "tau", "gradient_steps", "history_length", "n_steps")
ZOO_MODEL_SETTINGS += ("cluster_freq", "cluster_sample_ratio", "ent_coef", "target_update_interval")


def assert_zoo_entry_reached(model, entry: dict) -> None:
    """
    Check that an RL Zoo entry's settings are the model's: the scalar ones, ``learning_rate`` and ``train_freq`` where
    they are numbers, every item of ``policy_kwargs`` and the noise's scale.

    :param model: the model that the RL Zoo's experiment manager built for the entry
    :param entry: the hyperparameter file's entry, as read from YAML
    """
    for key in ZOO_MODEL_SETTINGS:
        if key in entry:
            assert getattr(model, key) == entry[key], key
    if isinstance(entry.get("learning_rate"), float):
        assert model.lr_schedule(1.0) == entry["learning_rate"]
    if isinstance(entry.get("train_freq"), int):
        assert model.train_freq.frequency == entry["train_freq"]
    if "policy_kwargs" in entry:
        # The RL Zoo evaluates the text as Python; our files use dict(...) only
        expected = eval(entry["policy_kwargs"], {"__builtins__": {}, "dict": dict})
        assert {key: model.policy_kwargs.get(key) for key in expected} == expected
    if "noise_std" in entry:
        np.testing.assert_allclose(model.action_noise._sigma, entry["noise_std"])
