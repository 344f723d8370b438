"""Per-cluster sampling of MultiViewReplayBuffer and the periodic clustering of MVRL."""

import numpy as np
import pandas as pd
import pytest
from conftest import TINY_POLICY
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.save_util import save_to_pkl

from sb3_mvrl import MVRL, MultiViewReplayBuffer


def filled_buffer(counting_env_fn, ratio: float, size: int = 200, n_envs: int = 2) -> MultiViewReplayBuffer:
    env = make_vec_env(counting_env_fn, n_envs=n_envs, seed=0)
    buffer = MultiViewReplayBuffer(
        size * n_envs, env.observation_space, env.action_space, n_envs=n_envs, history_length=3, cluster_sample_ratio=ratio
    )
    obs = env.reset()
    for _ in range(size):
        action = np.random.uniform(-1, 1, size=(n_envs, 2)).astype(np.float32)
        next_obs, reward, done, infos = env.step(action)
        buffer.add(obs, next_obs, action, reward, done, infos)
        obs = next_obs
    return buffer


def small_mvrl(env, history_length: int = 3, policy_kwargs: dict | None = None, **kwargs) -> MVRL:
    """An MVRL with a tiny policy, quick to cluster, clustering on; ``kwargs`` override the short schedule."""
    schedule = {"learning_starts": 20, "batch_size": 16, "cluster_sample_ratio": 0.15, **kwargs}
    policy_kwargs = policy_kwargs or TINY_POLICY
    return MVRL("MlpMultiViewPolicy", env, history_length=history_length, policy_kwargs=policy_kwargs, **schedule)


def imbalanced_labels(n: int) -> np.ndarray:
    # 80% / 15% / 5%: a uniform batch is far from balanced
    labels = np.repeat([0, 1, 2], [int(0.8 * n), int(0.15 * n), n - int(0.8 * n) - int(0.15 * n)])
    return labels[np.random.default_rng(n).permutation(n)]


def batch_clusters(buffer: MultiViewReplayBuffer, batch_size: int) -> np.ndarray:
    np.random.seed(1)
    samples = buffer.sample(batch_size)
    # The CountingEnv observation identifies the transition: look its label up
    slot_env = {(float(o[0]), float(o[1])): i for i, o in enumerate(buffer.observations.reshape(-1, 3))}
    flat = [slot_env[(float(o[0]), float(o[1]))] for o in samples.observations.numpy()]
    return buffer.labels.reshape(-1)[flat]


def test_ratio_one_is_balanced(counting_env_fn):
    buffer = filled_buffer(counting_env_fn, ratio=1.0)
    buffer.set_labels(imbalanced_labels(400))
    counts = np.bincount(batch_clusters(buffer, 301), minlength=3)
    assert counts.sum() == 301 and counts.max() - counts.min() <= 1


def test_ratio_zero_is_uniform(counting_env_fn):
    buffer = filled_buffer(counting_env_fn, ratio=0.0)
    buffer.set_labels(imbalanced_labels(400))
    counts = np.bincount(batch_clusters(buffer, 2000), minlength=3) / 2000
    np.testing.assert_allclose(counts, [0.8, 0.15, 0.05], atol=0.04)


def test_partial_ratio_mixes(counting_env_fn):
    buffer = filled_buffer(counting_env_fn, ratio=0.5)
    buffer.set_labels(imbalanced_labels(400))
    share = np.bincount(batch_clusters(buffer, 3000), minlength=3) / 3000
    # Half balanced (1/3 each), half uniform
    np.testing.assert_allclose(share, 0.5 / 3 + 0.5 * np.array([0.8, 0.15, 0.05]), atol=0.04)


def test_unlabelled_never_in_cluster_part_and_small_clusters_repeat(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    buffer = filled_buffer(counting_env_fn, ratio=1.0, size=50, n_envs=1)
    labels = np.zeros(50, dtype=int)
    labels[:2] = 1  # a cluster of two, smaller than its share
    buffer.set_labels(labels)
    obs = env.reset()
    for _ in range(30):  # overwrite 30 slots (wrap-around): they become unlabelled
        next_obs, reward, done, infos = env.step(np.zeros((1, 2), dtype=np.float32))
        buffer.add(obs, next_obs, np.zeros((1, 2), dtype=np.float32), reward, done, infos)
        obs = next_obs
    assert (buffer.labels == -1).sum() == 30
    for _ in range(50):
        flat = buffer.sample_per_cluster(20)
        assert np.all(buffer.labels.reshape(-1)[flat] >= 0)
        assert len(flat) == 20
    # Slots 0 and 1 were overwritten: cluster 1 is gone, cluster 0 takes the whole share
    assert buffer.labels[0, 0] == -1 and np.all(buffer.labels.reshape(-1)[buffer.sample_per_cluster(20)] == 0)
    buffer.set_labels(np.r_[np.ones(2), np.zeros(48)].astype(int))
    # 10 draws from a cluster of 2 all land on one member 1 time in 512: seeded
    np.random.seed(0)
    flat = buffer.sample_per_cluster(20)
    ones = flat[buffer.labels.reshape(-1)[flat] == 1]
    assert len(ones) == 10 and len(np.unique(ones)) == 2


def test_bad_labels_and_ratio(counting_env_fn):
    buffer = filled_buffer(counting_env_fn, ratio=0.5, size=10)
    with pytest.raises(ValueError, match="Expected 20 non-negative labels"):
        buffer.set_labels(np.zeros(5, dtype=int))
    with pytest.raises(ValueError, match="cluster_sample_ratio must be in"):
        MVRL("MlpMultiViewPolicy", "Pendulum-v1", cluster_sample_ratio=1.5)


def test_mvrl_clusters_on_schedule_and_logs(tmp_path, counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=2, seed=0)
    model = small_mvrl(
        env,
        history_length=4,
        learning_starts=50,
        batch_size=32,
        cluster_freq=100,
        cluster_sample_ratio=0.5,
        batch_size_growth=True,
        seed=0,
    )
    model.set_logger(configure(str(tmp_path), ["csv"]))
    batch_sizes = []
    sample = model.replay_buffer.sample

    def recording_sample(batch_size, env=None):
        batch_sizes.append((model.num_timesteps, batch_size))
        return sample(batch_size, env)

    model.replay_buffer.sample = recording_sample
    model.learn(340, log_interval=1)
    # 2 envs: 340 steps -> clusterings at 100, 200, 300
    assert model._n_clusterings == 3
    # The paper's growth: 32 * (k + 8) // 8 after k clusterings (the clustering of a step runs before its update)
    expected = {step: 32 * (8 + min(3, step // 100)) // 8 for step, _ in batch_sizes}
    assert batch_sizes == [(step, expected[step]) for step, _ in batch_sizes]
    assert {size for _, size in batch_sizes} == {32, 36, 40, 44}
    labels = model.replay_buffer.labels[: model.replay_buffer.size()]
    # Transitions added after the last clustering (steps 300..340 -> 20 slots) are unlabelled
    assert (labels == -1).sum() == 2 * 20 and set(np.unique(labels[labels >= 0])) <= {0, 1, 2}
    model.logger.close()
    log = pd.read_csv(tmp_path / "progress.csv")
    for key in (
        "cluster/size_0",
        "cluster/view_weight_history",
        "cluster/view_weight_future",
        "cluster/inertia",
        "cluster/seconds",
    ):
        assert key in log.columns and log[key].notna().any(), key
    assert log["cluster/n_clusterings"].max() == 3
    sizes = log[["cluster/size_0", "cluster/size_1", "cluster/size_2"]].dropna().iloc[0]
    assert sizes.sum() == 2 * 50  # first clustering at step 100: 50 slots x 2 envs


def test_labels_survive_replay_buffer_save_load(tmp_path, counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    model = small_mvrl(env, cluster_freq=60, cluster_sample_ratio=0.5)
    model.learn(80)
    model.save_replay_buffer(tmp_path / "buffer")
    other = small_mvrl(env, cluster_freq=60, cluster_sample_ratio=0.5)
    other.load_replay_buffer(tmp_path / "buffer")
    np.testing.assert_array_equal(other.replay_buffer.labels, model.replay_buffer.labels)
    assert (model.replay_buffer.labels >= 0).sum() == 60
    for a, b in zip(other.replay_buffer._cluster_members, model.replay_buffer._cluster_members, strict=True):
        np.testing.assert_array_equal(a, b)


def test_clustering_schedule_restarts_with_learn(counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    model = small_mvrl(env, cluster_freq=30)
    model.learn(90)
    assert model._n_clusterings == 3
    model.learn(90)  # reset_num_timesteps=True: the schedule starts again
    assert model._n_clusterings == 6
    model.learn(30, reset_num_timesteps=False)
    assert model._n_clusterings == 7


def test_buffer_reset_forgets_labels(counting_env_fn):
    buffer = filled_buffer(counting_env_fn, ratio=1.0, size=20)
    buffer.set_labels(np.zeros(40, dtype=int))
    buffer.reset()
    assert buffer.size() == 0 and np.all(buffer.labels == -1) and len(buffer.sample_per_cluster(10)) == 0


def test_loaded_buffer_samples_with_the_model_ratio(tmp_path, counting_env_fn):
    env = make_vec_env(counting_env_fn, n_envs=1, seed=0)
    model = small_mvrl(env, cluster_sample_ratio=0.5)
    model.save_replay_buffer(tmp_path / "buffer")
    other = small_mvrl(env, cluster_sample_ratio=0.0)
    other.load_replay_buffer(tmp_path / "buffer")
    assert other.replay_buffer.cluster_sample_ratio == 0.0
    # And MVRL.load(..., cluster_sample_ratio=0) with its buffer: batches are uniform over imbalanced clusters
    labelled = filled_buffer(counting_env_fn, ratio=0.5, size=400, n_envs=1)
    labelled.set_labels(imbalanced_labels(400))
    save_to_pkl(tmp_path / "labelled", labelled)
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=env, cluster_sample_ratio=0.0)
    loaded.load_replay_buffer(tmp_path / "labelled")
    counts = np.bincount(batch_clusters(loaded.replay_buffer, 2000), minlength=3) / 2000
    np.testing.assert_allclose(counts, [0.8, 0.15, 0.05], atol=0.04)
    mismatched = small_mvrl(env, history_length=4)
    with pytest.raises(ValueError, match="history_length=3"):
        mismatched.load_replay_buffer(tmp_path / "buffer")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"clustering_kwargs": {"n_init": 0}}, "n_init must be >= 1"),
        ({"clustering_kwargs": {"max_fit_samples": 2}}, "max_fit_samples=2 should be >= n_clusters=3"),
        ({"policy_delay": 0}, "policy_delay must be at least 1"),
        ({"replay_buffer_kwargs": {"history_length": 4}}, "set it once"),
    ],
)
def test_bad_clustering_and_update_settings_raise_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MVRL("MlpMultiViewPolicy", "Pendulum-v1", **kwargs)


def test_clustering_waits_for_as_many_transitions_as_clusters(counting_env_fn):
    model = small_mvrl(make_vec_env(counting_env_fn, n_envs=1, seed=0), cluster_freq=2, learning_starts=5)
    model.learn(10)
    # Due at step 2 with only 2 stored transitions for 3 clusters: it runs at step 3, then at 5, 7 and 9
    assert model._n_clusterings == 4
    assert (model.replay_buffer.labels[:9] >= 0).all()


@pytest.mark.parametrize(
    "views", [("present", "future"), ("history", "future"), ("history", "present"), ("history",), ("present",)]
)
def test_clustering_with_each_view_ablated(counting_env_fn, views):
    model = small_mvrl(
        make_vec_env(counting_env_fn, n_envs=1, seed=0),
        cluster_freq=40,
        cluster_sample_ratio=0.5,
        policy_kwargs={**TINY_POLICY, "views": views},
        seed=0,
    )
    model.learn(80)
    assert model._n_clusterings == 2
    labels = model.replay_buffer.labels[:80, 0]
    assert set(np.unique(labels)) == {0, 1, 2}
    # The clustering views: the history encoding only with a history view; present and future always
    names = [key.removeprefix("cluster/view_weight_") for key in model.logger.name_to_value if "view_weight" in key]
    assert names == (["history"] if "history" in views else []) + ["present", "future"]
    weights = [model.logger.name_to_value[f"cluster/view_weight_{name}"] for name in names]
    assert sum(weights) == pytest.approx(1.0)
