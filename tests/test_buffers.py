"""MultiViewReplayBuffer: windows rebuilt from flat storage match what the policy saw, and masking is exact."""

import numpy as np
import pytest
import torch as th
from conftest import TINY_POLICY, assert_buffer_matches_logs, env_logs
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl import MVRL, MultiViewReplayBuffer

HISTORY = 5


class WindowRecorder(BaseCallback):
    """At every step, checks the transition stored at the previous step against the window the policy acted on."""

    def __init__(self):
        super().__init__()
        self.previous: tuple | None = None
        self.checked = 0
        self.next_checked = 0

    def _on_step(self) -> bool:
        buffer: MultiViewReplayBuffer = self.model.replay_buffer
        history = self.model._history
        if self.previous is not None:
            window, slot = self.previous
            n_envs = buffer.n_envs
            samples = buffer.get_samples(np.full(n_envs, slot), np.arange(n_envs))
            np.testing.assert_array_equal(samples.history_observations.numpy(), window.observations)
            np.testing.assert_array_equal(samples.history_actions.numpy(), window.actions)
            np.testing.assert_array_equal(samples.history_mask.numpy(), window.mask)
            # Where the episode went on, the next window is the one the policy acts on now
            dones = self.locals["dones"]
            previous_dones = buffer.dones[slot].astype(bool) | (buffer.timeouts[slot] > 0)
            for env_idx in np.flatnonzero(~previous_dones):
                np.testing.assert_array_equal(
                    samples.next_history_observations[env_idx].numpy(), history.observations[env_idx]
                )
                np.testing.assert_array_equal(samples.next_history_actions[env_idx].numpy(), history.actions[env_idx])
                np.testing.assert_array_equal(samples.next_history_mask[env_idx].numpy(), history.mask[env_idx])
                self.next_checked += 1
            assert dones.shape == (n_envs,)
            self.checked += n_envs
        self.previous = (history, buffer.pos)
        return True


def make_model(env, buffer_size: int, **kwargs) -> MVRL:
    return MVRL(
        "MlpMultiViewPolicy",
        env,
        buffer_size=buffer_size,
        history_length=HISTORY,
        learning_starts=60,
        batch_size=16,
        policy_kwargs=TINY_POLICY,
        seed=0,
        **kwargs,
    )


def test_window_equals_acting_window(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=3, seed=1)
    model = make_model(env, buffer_size=3 * 20)
    recorder = WindowRecorder()
    model.learn(150, callback=recorder)
    assert model.replay_buffer.full, "the buffer must wrap around for this test"
    assert recorder.checked >= 3 * 45
    assert recorder.next_checked > 0
    # Some windows were partly padding, some full: both cases were compared
    mask = model.replay_buffer.get_samples(np.arange(20), np.zeros(20, dtype=int)).history_mask.numpy()
    assert (mask.sum(axis=1) < HISTORY).any() and (mask.sum(axis=1) == HISTORY).any()


def expected_mask(buffer: MultiViewReplayBuffer, slots: np.ndarray, envs: np.ndarray) -> np.ndarray:
    """A step belongs in the window iff the slot still holds the same episode, exactly ``back`` steps earlier."""
    episode, step = buffer.observations[slots, envs, 0], buffer.observations[slots, envs, 1]
    back = np.arange(HISTORY, 0, -1)
    window_slots = (slots[:, None] - back[None, :]) % buffer.buffer_size
    stored = buffer.observations[window_slots, envs[:, None]]
    return ((stored[..., 0] == episode[:, None]) & (stored[..., 1] == step[:, None] - back[None, :])).astype(np.float32)


def test_masking_after_wraparound(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=3, seed=2)
    model = make_model(env, buffer_size=3 * 16)
    model.learn(200)
    buffer = model.replay_buffer
    slots = np.repeat(np.arange(buffer.buffer_size), buffer.n_envs)
    envs = np.tile(np.arange(buffer.n_envs), buffer.buffer_size)
    samples = buffer.get_samples(slots, envs)
    mask = samples.history_mask.numpy()
    np.testing.assert_array_equal(mask, expected_mask(buffer, slots, envs))
    # The oldest slot has nothing before it that is still stored
    assert mask[slots == buffer.pos].sum() == 0
    # Every unmasked entry is from the same episode, in order; padding is exactly zero
    history = samples.history_observations.numpy()
    episode = buffer.observations[slots, envs, 0]
    step = buffer.observations[slots, envs, 1]
    back = np.arange(HISTORY, 0, -1)
    valid = mask > 0
    assert np.all(history[..., 0][valid] == np.broadcast_to(episode[:, None], valid.shape)[valid])
    assert np.all(history[..., 1][valid] == (step[:, None] - back)[valid])
    assert np.all(history[~valid] == 0) and np.all(samples.history_actions.numpy()[~valid] == 0)
    # The next window is the current one shifted by one, ending with the transition itself
    next_mask = samples.next_history_mask.numpy()
    np.testing.assert_array_equal(next_mask[:, :-1], mask[:, 1:])
    assert np.all(next_mask[:, -1] == 1)
    np.testing.assert_array_equal(samples.next_history_observations.numpy()[:, -1], samples.observations.numpy())
    np.testing.assert_array_equal(samples.next_history_actions.numpy()[:, -1], samples.actions.numpy())


def test_truncation_bootstraps_but_window_ends(counting_env_fn):
    env = make_vec_env(lambda: counting_env_fn(p_terminate=0.0, max_steps=4), n_envs=2, seed=3)
    model = make_model(env, buffer_size=100)
    model.learn(40)
    buffer = model.replay_buffer
    slots = np.repeat(np.arange(buffer.pos), 2)
    envs = np.tile(np.arange(2), buffer.pos)
    samples = buffer.get_samples(slots, envs)
    step = buffer.observations[slots, envs, 1]
    # Truncated, never terminated: no done is seen by the critic
    assert buffer.timeouts[: buffer.pos].sum() > 0
    assert samples.dones.sum() == 0
    # The first step of an episode has an empty window, the k-th step has k real steps
    np.testing.assert_array_equal(samples.history_mask.numpy().sum(axis=1), np.minimum(step, HISTORY))


def test_vecnormalize_windows(counting_env_fn):
    env = VecNormalize(make_vec_env(counting_env_fn, n_envs=2, seed=4), norm_reward=True)
    # 2 x 60 slots for 80 steps per env: the buffer wraps around
    model = make_model(env, buffer_size=2 * 60)
    model.learn(160)
    assert model.replay_buffer.full
    # Observations, next observations and rewards normalised with the current statistics, padding exactly zero
    assert assert_buffer_matches_logs(model.replay_buffer, env_logs(env), env=env) == 2 * 60


def run_case(rng: np.random.Generator, counting_env_fn) -> int:
    """One random run (no training: random actions), compared with the envs' logs; returns the transitions checked."""
    n_envs, history_length = int(rng.integers(1, 4)), int(rng.integers(1, 7))
    steps = int(rng.integers(5, 60))
    # Per-env buffer smaller or larger than the run
    size = int(rng.integers(2, 2 * steps))
    p_terminate, max_steps = float(rng.choice([0.0, 0.1, 0.4])), int(rng.integers(1, 16))
    env = make_vec_env(lambda: counting_env_fn(p_terminate, max_steps), n_envs=n_envs, seed=int(rng.integers(1000)))
    model = MVRL(
        "MlpMultiViewPolicy",
        env,
        buffer_size=size * n_envs,
        history_length=history_length,
        learning_starts=10**9,
        cluster_sample_ratio=0.0,
        replay_buffer_kwargs={"handle_timeout_termination": bool(rng.random() < 0.8)},
        policy_kwargs=TINY_POLICY,
        seed=int(rng.integers(1000)),
    )
    model.learn(steps * n_envs)
    # A second call continues the episodes or resets the envs
    model.learn(int(rng.integers(1, 30)) * n_envs, reset_num_timesteps=bool(rng.random() < 0.5))
    return assert_buffer_matches_logs(model.replay_buffer, env_logs(env))


def test_windows_match_the_env_logs_in_random_runs(counting_env_fn):
    rng = np.random.default_rng(0)
    checked = sum(run_case(rng, counting_env_fn) for _ in range(150))
    assert checked > 5_000


def test_memory_per_transition_independent_of_history_length(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1)
    sizes = []
    for history_length in (1, 15, 64):
        buffer = MultiViewReplayBuffer(1000, env.observation_space, env.action_space, history_length=history_length)
        sizes.append(sum(a.nbytes for a in vars(buffer).values() if isinstance(a, np.ndarray)))
    plain = ReplayBuffer(1000, env.observation_space, env.action_space)
    plain_size = sum(a.nbytes for a in vars(plain).values() if isinstance(a, np.ndarray))
    assert sizes[0] == sizes[1] == sizes[2]
    # An int32 step counter and an int16 cluster label per transition on top of SB3's buffer (plus per-env counters)
    assert sizes[0] - plain_size == 1000 * (4 + 2) + 4


def test_replay_buffer_save_load_round_trip(tmp_path, counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=2, seed=5)
    model = make_model(env, buffer_size=2 * 30)
    model.learn(90)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = make_model(make_vec_env(counting_env_fn, n_envs=2, seed=6), buffer_size=2 * 30)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    before, after = model.replay_buffer, other.replay_buffer
    assert isinstance(after, MultiViewReplayBuffer)
    assert (after.pos, after.full, after.history_length) == (before.pos, before.full, before.history_length)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts", "episode_steps"):
        np.testing.assert_array_equal(getattr(after, name), getattr(before, name))
    slots = np.repeat(np.arange(30), 2)
    envs = np.tile(np.arange(2), 30)
    for a, b in zip(before.get_samples(slots, envs), after.get_samples(slots, envs), strict=True):
        if a is not None:
            assert th.equal(a, b)


def test_bad_buffer_arguments(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1)
    with pytest.raises(ValueError, match="optimize_memory_usage=False"):
        MultiViewReplayBuffer(100, env.observation_space, env.action_space, optimize_memory_usage=True)
    with pytest.raises(ValueError, match="history_length must be at least 1"):
        MultiViewReplayBuffer(100, env.observation_space, env.action_space, history_length=0)


def test_load_replay_buffer_checks_before_installing(tmp_path, counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=2, seed=5)
    model = make_model(env, buffer_size=2 * 30)
    model.learn(20)
    model.save_replay_buffer(tmp_path / "good.pkl")
    make_model(make_vec_env(counting_env_fn, n_envs=1), buffer_size=30).save_replay_buffer(tmp_path / "one_env.pkl")
    pendulum = make_vec_env("Pendulum-v1", n_envs=2)
    MVRL("MlpMultiViewPolicy", pendulum, history_length=HISTORY, buffer_size=60).save_replay_buffer(tmp_path / "pendulum.pkl")
    plain = ReplayBuffer(30, env.observation_space, env.action_space, n_envs=2)
    save_to_pkl(tmp_path / "plain.pkl", plain)
    other = make_model(make_vec_env(counting_env_fn, n_envs=2, seed=6), buffer_size=2 * 30)
    installed = other.replay_buffer
    for name, match in [
        ("plain.pkl", "holds a ReplayBuffer"),
        ("one_env.pkl", "n_envs=1, the model 2"),
        ("pendulum.pkl", "has observation_space="),
    ]:
        with pytest.raises(ValueError, match=match):
            other.load_replay_buffer(tmp_path / name)
        assert other.replay_buffer is installed
    longer = MVRL("MlpMultiViewPolicy", other.get_env(), history_length=HISTORY + 1, buffer_size=60, policy_kwargs=TINY_POLICY)
    installed = longer.replay_buffer
    with pytest.raises(ValueError, match=f"history_length={HISTORY}, the model {HISTORY + 1}"):
        longer.load_replay_buffer(tmp_path / "good.pkl")
    assert longer.replay_buffer is installed
    other.load_replay_buffer(tmp_path / "good.pkl")
    assert other.replay_buffer.pos == 10
    # By default the episodes the buffer was saved in the middle of end there: the next transitions start new windows
    assert model.replay_buffer._current_episode_steps.any()
    assert not other.replay_buffer._current_episode_steps.any()
    other.load_replay_buffer(tmp_path / "good.pkl", truncate_last_traj=False)
    np.testing.assert_array_equal(other.replay_buffer._current_episode_steps, model.replay_buffer._current_episode_steps)


@pytest.mark.parametrize("restart", [False, True])
def test_save_load_and_train_on_keeps_windows_and_schedule(tmp_path, counting_env_fn, restart):
    env = make_vec_env(counting_env_fn, n_envs=2, seed=7)
    # 40 slots per env for 90 steps per env: the loaded buffer wraps around while training on
    model = make_model(env, buffer_size=2 * 40, cluster_freq=50, cluster_sample_ratio=0.5)
    model.learn(120)
    assert (model._n_clusterings, model._last_clustering_step) == (2, 100)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    logs = env_logs(env)
    if restart:
        # As in a new process: new envs, which SB3 resets (force_reset=True)
        env = make_vec_env(counting_env_fn, n_envs=2, seed=8)
        loaded = MVRL.load(tmp_path / "model", env=env)
    else:
        # The same envs, whose episodes go on (force_reset=False)
        loaded = MVRL.load(tmp_path / "model", env=env, force_reset=False)
    # Going on with the very envs the buffer ends with: its episodes are not cut (on a reset, _setup_learn cuts them)
    loaded.load_replay_buffer(tmp_path / "buffer", truncate_last_traj=restart)
    np.testing.assert_array_equal(loaded.replay_buffer.labels, model.replay_buffer.labels)
    loaded.learn(60, reset_num_timesteps=False)
    # The schedule goes on: one more clustering, at step 150
    assert (loaded._n_clusterings, loaded._last_clustering_step, loaded.num_timesteps) == (3, 150, 180)
    if restart:
        logs = [old + new for old, new in zip(logs, env_logs(env), strict=True)]
    else:
        logs = env_logs(env)
        # Episodes went on across the load: some windows hold steps from before it
        assert any(step.observation[1] > 0 for log in env_logs(env) for step in log[60:61])
    assert assert_buffer_matches_logs(loaded.replay_buffer, logs) == 2 * 40
