"""The method's parts: the clustering views, the action-aware future head, the history learning rate, the schedule."""

import warnings

import numpy as np
import pytest
import torch as th
from sklearn.metrics import adjusted_rand_score
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl import MVRL
from sb3_mvrl.mvrl.policies import FutureTargetNorm, MultiViewPolicy, UnitScale, future_loss

SMALL_POLICY = dict(net_arch=[16], history_hidden_size=16, present_dim=16, future_dim=8)
# The unit scale as it was before it became the default: max(1, RMS), the RMS running over the training batches
RUNNING_SCALE = {"history_unit_scale": True, "history_scale_bound": 1.0, "history_scale_fixed": False}
RAW_INPUT = {"history_unit_scale": False}


def make_model(counting_env_fn, n_envs: int = 1, history_length: int = 5, **kwargs) -> MVRL:
    env = make_vec_env(counting_env_fn, n_envs=n_envs, seed=0)
    kwargs.setdefault("policy_kwargs", SMALL_POLICY)
    model = MVRL("MlpMultiViewPolicy", env, history_length=history_length, buffer_size=4_000, seed=0, **kwargs)
    # What learn() would set up: clustering and train() log
    model.set_logger(Logger(None, []))
    return model


def add(model: MVRL, obs, next_obs, action, reward, done) -> None:
    """One transition per env, as the training loop stores it."""
    n_envs = model.n_envs
    model.replay_buffer.add(
        np.asarray(obs, dtype=np.float32).reshape(n_envs, -1),
        np.asarray(next_obs, dtype=np.float32).reshape(n_envs, -1),
        np.asarray(action, dtype=np.float32).reshape(n_envs, -1),
        np.asarray(reward, dtype=np.float32).reshape(n_envs),
        np.asarray(done, dtype=bool).reshape(n_envs),
        [{} for _ in range(n_envs)],
    )


def test_future_view_is_the_stored_future(counting_env_fn):
    # Two envs, one step each: the same (empty) window, observation and action, different next observation and reward
    model = make_model(counting_env_fn, n_envs=2)
    obs, action = np.ones((2, 3)), np.full((2, 2), 0.5)
    add(model, obs, [[1.0, 2.0, 3.0], [-3.0, 0.0, 7.0]], action, [1.0, -2.0], [False, False])
    history, present, future = model.clustering_views(np.array([0, 0]), np.array([0, 1]))
    th.testing.assert_close(history[0], history[1])
    th.testing.assert_close(present[0], present[1])
    assert not th.allclose(future[0], future[1])
    # The future view embeds (next observation, reward) as the present view embeds (observation, action)
    extractor = model.critic.features_extractor
    next_obs = th.tensor([[1.0, 2.0, 3.0]])
    th.testing.assert_close(future[0], th.cat([extractor.encode_observation(next_obs), th.tensor([1.0])[None]], dim=1)[0])


def planted_buffer(model: MVRL, kind: str, n_per_cluster: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """
    Fill the buffer with three clusters of transitions that differ only in one view: the other views of these
    transitions share one distribution.

    A window is made of earlier transitions, so clusters that differ only in the history need context steps
    that differ in the present: with ``history_length=1`` each cluster is one long episode that alternates a
    context step (observation from the cluster, the previous target in its window) and a target step
    (everything common, the context step in its window): six groups, three of them planted in the history.

    :return: the true cluster of every stored transition, and a mask of the planted ones (all but the contexts)
    """
    rng = np.random.default_rng(seed)
    centres = 4.0 * np.eye(3)
    truth, planted = [], []

    def common() -> np.ndarray:
        return rng.normal(0.0, 0.3, size=3)

    def action() -> np.ndarray:
        return rng.uniform(-1, 1, size=2)

    if kind == "history":
        for cluster in range(3):
            for repeat in range(n_per_cluster):
                add(model, centres[cluster] + rng.normal(0.0, 0.3, size=3), common(), np.zeros(2), rng.normal(), False)
                # Quiet targets: a present blob as wide as the clusters would let k-means split it instead
                add(model, rng.normal(0.0, 0.05, size=3), common(), np.zeros(2), rng.normal(), repeat == n_per_cluster - 1)
                truth += [cluster] * 2
                planted += [False, True]
        return np.array(truth), np.array(planted)
    clusters = rng.permutation(np.repeat(np.arange(3), n_per_cluster))
    for step, cluster in enumerate(clusters):
        centre = centres[cluster] + rng.normal(0.0, 0.3, size=3)
        # One episode: windows of common observations (the stored next observation is not in a window)
        last = step == len(clusters) - 1
        if kind == "future":
            add(model, common(), centre, action(), rng.normal(), last)
        else:
            add(model, centre, common(), action(), rng.normal(), last)
    return clusters, np.ones(len(clusters), dtype=bool)


@pytest.mark.parametrize("kind", ["future", "present", "history"])
def test_cluster_replay_buffer_recovers_planted_clusters(counting_env_fn, kind):
    # Planted in the history, the context steps are three more clusters (they differ in the present). Planted in
    # the present, the policy has no history view: every window would hold earlier transitions' clusters
    n_clusters = 6 if kind == "history" else 3
    views = ("present", "future") if kind == "present" else ("history", "present", "future")
    policy_kwargs = {**SMALL_POLICY, "views": views}
    model = make_model(
        counting_env_fn,
        history_length=1,
        n_clusters=n_clusters,
        cluster_sample_ratio=0.15,
        clustering_kwargs=dict(n_init=10),
        policy_kwargs=policy_kwargs,
    )
    truth, planted = planted_buffer(model, kind)
    model.cluster_replay_buffer()
    labels = model.replay_buffer.labels[: model.replay_buffer.size(), 0]
    assert adjusted_rand_score(truth[planted], labels[planted]) >= 0.9


def assert_future_loss_trains_the_head(model: MVRL, factor: float = 0.5) -> None:
    """Train on transitions whose next observation depends on the action: the head's error must drop by ``factor``."""
    policy, extractor = model.policy, model.critic.features_extractor
    rng = np.random.default_rng(0)
    for _ in range(300):
        obs, action = rng.normal(size=3), rng.uniform(-1, 1, size=2)
        add(model, obs, np.r_[obs[:1] + action.sum(), obs[1:]], action, action[0], True)

    data = model.replay_buffer.get_samples(np.arange(300), np.zeros(300, dtype=int))
    if policy.future_norm is not None:
        # Errors before and after training in the same units: the statistics of the stored transitions
        policy.future_targets(data.next_observations, data.rewards, update=True)

    def head_error() -> float:
        with th.no_grad():
            window = (data.history_observations, data.history_actions, data.history_mask)
            prediction = policy.critic.future_prediction(extractor(data.observations, *window), data.actions)
            return future_loss(prediction, *policy.future_targets(data.next_observations, data.rewards)).item()

    before = head_error()
    model.train(gradient_steps=300, batch_size=64)
    assert head_error() < factor * before


def test_future_action_head(counting_env_fn, tmp_path):
    model = make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, "future_action": True}, learning_rate=3e-3)
    policy = model.policy
    extractor = policy.critic.features_extractor
    # The encoder (what the actor reads) has no future part; the critic has the action-aware head
    assert extractor.future_head is None and policy.critic.future_head is not None
    assert extractor.features_dim == SMALL_POLICY["history_hidden_size"] + SMALL_POLICY["present_dim"]
    assert policy.actor.mu[0].in_features == extractor.features_dim
    features = th.randn(4, extractor.features_dim)
    actions = th.rand(2, 4, 2) * 2 - 1
    first, second = (policy.critic.future_prediction(features, a) for a in actions)
    assert first.shape == (4, 4) and not th.allclose(first, second)
    q_first, q_second = (policy.critic.q1_forward(features, a) for a in actions)
    assert not th.allclose(q_first, q_second)

    # The auxiliary loss trains the head: its error on the stored transitions falls
    assert_future_loss_trains_the_head(model)
    assert "train/future_loss" in model.logger.name_to_value

    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    assert loaded.policy.future_action and loaded.policy.critic.future_head is not None
    for (name, a), (_, b) in zip(policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name


@pytest.mark.parametrize("share", [True, False])
def test_history_learning_rate_reaches_exactly_the_history_encoder(counting_env_fn, share, tmp_path):
    schedule = LinearSchedule(1e-4, 1e-5, 1.0)
    model = make_model(
        counting_env_fn,
        learning_rate=1e-3,
        history_learning_rate=schedule,
        learning_starts=20,
        batch_size=16,
        policy_kwargs={**SMALL_POLICY, "share_features_extractor": share},
    )
    model.learn(100)
    progress = model._current_progress_remaining
    modules = [model.critic] + ([] if share else [model.actor])
    for module in [model.critic, model.actor]:
        groups = module.optimizer.param_groups
        assert groups[0]["lr"] == pytest.approx(1e-3)
        if module in modules:
            history_ids = {id(p) for p in module.features_extractor.history_parameters()}
            assert len(groups) == 2 and groups[1]["name"] == "history"
            assert {id(p) for p in groups[1]["params"]} == history_ids
            assert groups[1]["lr"] == pytest.approx(schedule(progress)) and schedule(progress) < 1e-4
            # Every other parameter is in the first group, once
            others = [id(p) for p in groups[0]["params"]]
            assert sorted(others + list(history_ids)) == sorted(id(p) for p in module.parameters())
        else:
            # The shared-encoder actor has no history parameters of its own
            assert len(groups) == 1
    assert model.logger.name_to_value["train/history_learning_rate"] == pytest.approx(schedule(progress))

    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    assert loaded.history_lr_schedule(0.5) == pytest.approx(schedule(0.5))
    assert loaded.critic.optimizer.param_groups[1]["name"] == "history"
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.critic.optimizer.param_groups[1]["lr"] == pytest.approx(schedule(loaded._current_progress_remaining))
    assert loaded.critic.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)


def test_history_learning_rate_defaults_to_the_learning_rate(counting_env_fn):
    model = make_model(counting_env_fn, learning_rate=7e-4, history_learning_rate=None, learning_starts=20, batch_size=16)
    model.learn(40)
    assert [group["lr"] for group in model.critic.optimizer.param_groups] == pytest.approx([7e-4, 7e-4])


def test_param_groups_without_history_view(counting_env_fn):
    model = make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, "views": ("present", "future")})
    assert len(model.critic.optimizer.param_groups) == 1
    assert MultiViewPolicy.param_groups(model.critic)[0]["params"] == list(model.critic.parameters())


def test_history_gain_sets_the_initial_scale(counting_env_fn):
    model = make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, "history_gain": 0.1})
    norm = model.critic.features_extractor.history_norm
    assert th.equal(norm.weight, th.full_like(norm.weight, 0.1))
    history = model.critic.features_extractor.encode_views(th.zeros(2, 3), th.randn(2, 5, 3), th.rand(2, 5, 2), th.ones(2, 5))
    # LayerNorm output with zero bias: gain times unit-variance rows
    assert history["history"].std(dim=1, correction=0).mean().item() == pytest.approx(0.1, rel=1e-3)


def test_warns_when_clustering_never_runs(counting_env_fn):
    # learning_starts beyond the budget: the warning and the clustering dates need env steps only, no update
    model = make_model(counting_env_fn, cluster_freq=200, cluster_sample_ratio=0.15, learning_starts=100)
    with pytest.warns(UserWarning, match="before the first clustering at step 200"):
        model.learn(100)
    model = make_model(counting_env_fn, cluster_freq=200, cluster_sample_ratio=0.0, learning_starts=100)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(100)
    assert not [w for w in caught if "clustering" in str(w.message)]
    # Clustering within the budget: no warning either
    model = make_model(counting_env_fn, cluster_freq=40, cluster_sample_ratio=0.15, learning_starts=100)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(100)
    assert not [w for w in caught if "clustering" in str(w.message)] and model._n_clusterings == 2


def test_clustering_is_off_by_default(counting_env_fn):
    model = make_model(counting_env_fn, cluster_freq=200, learning_starts=100, batch_size=16)
    assert model.cluster_sample_ratio == 0.0 and model.replay_buffer.cluster_sample_ratio == 0.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(500)
    # Past two clustering dates: nothing clustered, no labels, no warning
    assert model._n_clusterings == 0 and not model.replay_buffer._cluster_members
    # Nor a warning that the budget ends before the first clustering
    model = make_model(counting_env_fn, cluster_freq=10_000, learning_starts=100, batch_size=16)
    with warnings.catch_warnings(record=True) as more:
        warnings.simplefilter("always")
        model.learn(200)
    assert not [w for w in caught + more if "clustering" in str(w.message)]
    # Settings that act only on clustering say so when it is off
    for ignored in ({"batch_size_growth": True}, {"clustering_kwargs": {"n_init": 2}}):
        with pytest.warns(UserWarning, match="act only with clustering on"):
            make_model(counting_env_fn, **ignored)


@pytest.mark.parametrize("future_action", [False, True])
def test_future_prediction_kept_out_of_the_features(counting_env_fn, future_action, tmp_path):
    policy_kwargs = {**SMALL_POLICY, "future_action": future_action, "future_features": False}
    model = make_model(counting_env_fn, policy_kwargs=policy_kwargs, learning_rate=3e-3)
    policy = model.policy
    extractor = policy.critic.features_extractor
    head = policy.critic.future_head if future_action else extractor.future_head
    assert head is not None
    # Actor and Q-networks read history and present only
    features_dim = SMALL_POLICY["history_hidden_size"] + SMALL_POLICY["present_dim"]
    assert extractor.features_dim == features_dim and policy.actor.mu[0].in_features == features_dim
    assert policy.critic.q_networks[0][0].in_features == features_dim + 2
    features, actions = th.randn(4, features_dim), th.rand(4, 2) * 2 - 1
    q_before = policy.critic.q1_forward(features, actions)
    prediction_before = policy.critic.future_prediction(features, actions)
    with th.no_grad():
        for parameter in head.parameters():
            parameter.add_(1.0)
    th.testing.assert_close(policy.critic.q1_forward(features, actions), q_before)
    assert prediction_before.shape == (4, 4)
    assert not th.allclose(policy.critic.future_prediction(features, actions), prediction_before)

    # The head's loss reaches the encoder (checked before training, which may silence some ReLUs), and trains the head
    window = (th.randn(8, 5, 3), th.rand(8, 5, 2) * 2 - 1, th.ones(8, 5))
    policy.zero_grad()
    prediction = policy.critic.future_prediction(extractor(th.randn(8, 3), *window), th.rand(8, 2) * 2 - 1)
    future_loss(prediction, th.randn(8, 3), th.randn(8, 1)).backward()
    assert extractor.present_net[0].weight.grad.abs().sum() > 0
    assert_future_loss_trains_the_head(model)

    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    assert not loaded.policy.future_features and not loaded.policy.critic.features_extractor.future_features
    for (name, a), (_, b) in zip(policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name


@pytest.mark.parametrize("future_action", [False, True])
@pytest.mark.parametrize("future_features", [False, True])
def test_future_loss_kept_out_of_the_present_mlp(counting_env_fn, future_action, future_features, tmp_path):
    settings = {**SMALL_POLICY, "future_action": future_action, "future_features": future_features}
    kept_out = make_model(counting_env_fn, policy_kwargs={**settings, "future_trains_present": False}, learning_rate=3e-3)
    reaching = make_model(counting_env_fn, policy_kwargs=settings, learning_rate=3e-3)
    reaching.policy.load_state_dict(kept_out.policy.state_dict())
    observations, next_observations, actions, rewards = th.randn(8, 3), th.randn(8, 3), th.rand(8, 2) * 2 - 1, th.randn(8, 1)
    window = (th.randn(8, 5, 3), th.rand(8, 5, 2) * 2 - 1, th.ones(8, 5))
    predictions, present_grads, history_grads = [], [], []
    for model in (kept_out, reaching):
        extractor = model.critic.features_extractor
        model.policy.zero_grad()
        prediction = model.critic.future_prediction(extractor(observations, *window), actions)
        future_loss(prediction, next_observations, rewards).backward()
        predictions.append(prediction.detach())
        present_grads.append(extractor.present_net[0].weight.grad)
        history_grads.append(extractor.history_gru.weight_ih_l0.grad.abs().sum())
    # The same prediction; only where its loss flows differs
    th.testing.assert_close(predictions[0], predictions[1])
    assert present_grads[0] is None or present_grads[0].abs().sum() == 0
    assert present_grads[1].abs().sum() > 0
    assert history_grads[0] > 0 and th.isclose(history_grads[0], history_grads[1])
    # Still trained by the auxiliary loss; less fast, since the present features it reads are not fitted to it
    assert_future_loss_trains_the_head(kept_out, factor=0.75)

    kept_out.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=kept_out.get_env())
    assert not loaded.policy.future_trains_present and not loaded.critic.features_extractor.future_trains_present


def test_history_symlog_transforms_only_the_history_input(counting_env_fn, tmp_path):
    model = make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, "history_symlog": True})
    plain = make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, **RAW_INPUT})
    symlog, raw = model.critic.features_extractor, plain.critic.features_extractor
    raw.load_state_dict(symlog.state_dict())
    observations, window = th.randn(4, 3), 30 * th.randn(4, 5, 3)
    actions, mask = th.rand(4, 5, 2), th.ones(4, 5)
    views = symlog.encode_views(observations, window, actions, mask)
    # The same weights reading symlog(window) by hand: the history view is the GRU on the transformed window
    by_hand = raw.encode_views(observations, th.sign(window) * th.log1p(window.abs()), actions, mask)
    th.testing.assert_close(views["history"], by_hand["history"])
    assert not th.allclose(views["history"], raw.encode_views(observations, window, actions, mask)["history"])
    # The present view reads the raw observation
    th.testing.assert_close(views["present"], by_hand["present"])
    # Every encoder of the policy has it, and save/load keeps it
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    for policy in (model.policy, loaded.policy):
        assert policy.history_symlog
        encoders = (policy.critic.features_extractor, policy.critic_target.features_extractor)
        assert all(encoder.history_symlog for encoder in encoders)
    assert not plain.policy.history_symlog and not raw.history_symlog


def test_unit_scale_brings_only_large_dimensions_to_unit_scale():
    scale = UnitScale(3)
    values = th.tensor([[0.3, -40.0, 0.0], [2.0, 7.0, 0.0]])
    # Before any statistics it is the identity, exactly
    assert th.equal(scale(values), values)
    rng = np.random.default_rng(0)
    # A joint angle (RMS 0.5), a joint velocity (RMS 10) and a dimension with a large mean and no spread (RMS 3)
    batch = rng.normal(loc=[0.0, 0.0, 3.0], scale=[0.5, 10.0, 1e-3], size=(4096, 3))
    scale.update(th.as_tensor(batch, dtype=th.float32))
    rms = np.sqrt((batch**2).mean(axis=0))
    expected_divisor = np.maximum(rms, 1.0)
    np.testing.assert_allclose(scale.scale().numpy(), expected_divisor, rtol=1e-4)
    assert scale.scale()[0].item() == 1.0
    scaled = scale(values)
    # The small dimension passes unchanged, bit for bit; the others are divided; zeros stay zeros
    assert th.equal(scaled[:, 0], values[:, 0])
    np.testing.assert_allclose(scaled[:, 1].numpy(), values[:, 1].numpy() / expected_divisor[1], rtol=1e-4)
    assert th.equal(scaled[:, 2], th.zeros(2))
    # Windows (batch, n, dim) are scaled per dimension too
    th.testing.assert_close(scale(values[None].expand(4, -1, -1)), scaled[None].expand(4, -1, -1))


def test_history_unit_scale_transforms_only_the_history_input(counting_env_fn, tmp_path):
    settings = {**SMALL_POLICY, "share_features_extractor": False}
    model = make_model(counting_env_fn, policy_kwargs={**settings, **RUNNING_SCALE})
    plain = make_model(counting_env_fn, policy_kwargs={**settings, **RAW_INPUT})
    policy = model.policy
    encoders = [policy.critic.features_extractor, policy.critic_target.features_extractor]
    encoders += [policy.actor.features_extractor, policy.actor_target.features_extractor]
    # One set of statistics for every encoder and target
    assert policy.history_scale is not None and all(encoder.history_scale is policy.history_scale for encoder in encoders)
    assert plain.policy.history_scale is None and plain.critic.features_extractor.history_scale is None

    # train() merges the observations of every batch into the statistics, once per gradient step
    rng = np.random.default_rng(0)
    for _ in range(300):
        obs, action = rng.normal(size=3) * [0.5, 20.0, 1.0], rng.uniform(-1, 1, size=2)
        # Episodes go on, so that the windows the GRU reads in train() hold real (scaled) steps, not padding only
        add(model, obs, obs, action, 0.0, False)
    model.train(gradient_steps=6, batch_size=32)
    assert policy.history_scale.count.item() == 6 * 32
    divisor = policy.history_scale.scale()
    assert divisor[0].item() == 1.0 and divisor[1].item() > 10.0

    # The history view is the GRU on the window divided by the divisor; the present view reads the raw observation
    scaled, raw = policy.critic.features_extractor, plain.critic.features_extractor
    raw.load_state_dict({k: v for k, v in scaled.state_dict().items() if not k.startswith("history_scale.")})
    observations, window = th.randn(4, 3), 20 * th.randn(4, 5, 3)
    actions, mask = th.rand(4, 5, 2), th.ones(4, 5)
    with th.no_grad():
        views = scaled.encode_views(observations, window, actions, mask)
        by_hand = raw.encode_views(observations, window / divisor, actions, mask)
        th.testing.assert_close(views["history"], by_hand["history"])
        assert not th.allclose(views["history"], raw.encode_views(observations, window, actions, mask)["history"])
        th.testing.assert_close(views["present"], by_hand["present"])

    # Save/load keeps the setting and the statistics exactly, shared again by every encoder
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    assert (
        loaded.policy.history_unit_scale
        and loaded.policy.critic_target.features_extractor.history_scale is loaded.policy.history_scale
    )
    for name in ("mean", "var", "count"):
        assert th.equal(getattr(loaded.policy.history_scale, name), getattr(policy.history_scale, name)), name


@pytest.mark.parametrize("scaling", [RUNNING_SCALE, {}], ids=["running", "default"])
def test_unit_scale_changes_nothing_where_every_observation_is_small(scaling):
    # PendulumNoVel-v1 observes (cos, sin, 0): no dimension can exceed unit scale, so training with the default (a scale
    # fixed after exploration, with a bound of 2) or the running scale is training on the raw input, bit for bit (that
    # the scale does act on larger inputs is test_history_unit_scale_transforms_only_the_history_input's part)
    models = []
    for policy_kwargs in (scaling, RAW_INPUT):
        model = MVRL(
            "MlpMultiViewPolicy",
            "PendulumNoVel-v1",
            learning_starts=100,
            batch_size=64,
            buffer_size=1_000,
            policy_kwargs={**SMALL_POLICY, **policy_kwargs},
            seed=3,
            # Bit-identical runs: CUDA's GRU kernels are not deterministic
            device="cpu",
        )
        models.append(model.learn(300))
    scaled, plain = models
    assert plain.policy.history_scale is None
    if not scaling:
        assert (scaled.policy.history_unit_scale, scaled.policy.history_scale_bound, scaled.policy.history_scale_fixed) == (
            True,
            2.0,
            True,
        )
    # Running: every batch of the 200 gradient steps; fixed: the steps stored when training started, once
    fitted = scaled.learning_starts + 1 if scaled.policy.history_scale.fixed else 200 * scaled.batch_size
    assert scaled.policy.history_scale.count.item() == fitted
    assert th.equal(scaled.policy.history_scale.scale(), th.ones(3))
    plain_parameters = dict(plain.policy.named_parameters())
    for name, parameter in scaled.policy.named_parameters():
        assert th.equal(parameter, plain_parameters[name]), name


def test_unit_scale_bound_passes_dimensions_up_to_it():
    scale = UnitScale(3, bound=2.0)
    rng = np.random.default_rng(1)
    # RMS 1.5 (at most the bound: read as it is), 10 (brought down to the bound: divided by 5) and 0 (a padded zero)
    batch = rng.normal(loc=[1.5, 0.0, 0.0], scale=[1e-3, 10.0, 0.0], size=(8192, 3))
    scale.update(th.as_tensor(batch, dtype=th.float32))
    rms = np.sqrt((batch**2).mean(axis=0))
    np.testing.assert_allclose(scale.scale().numpy(), [1.0, rms[1] / 2.0, 1.0], rtol=1e-4)
    values = th.tensor([[1.7, -30.0, 0.0]])
    scaled = scale(values)
    assert scaled[0, 0].item() == values[0, 0].item() and scaled[0, 2].item() == 0.0
    assert scaled[0, 1].item() == pytest.approx(-30.0 * 2.0 / rms[1], rel=1e-4)
    # The bound of 1 is the running unit scale as it always was: max(1, RMS), bit for bit
    unit = UnitScale(3)
    unit.update(th.as_tensor(batch, dtype=th.float32))
    assert th.equal(unit.scale(), th.sqrt(unit.mean.square() + unit.var).clamp(min=1.0))
    with pytest.raises(ValueError, match="history_scale_bound>0"):
        UnitScale(3, bound=0.0)


def test_fixed_unit_scale_is_fitted_once_on_the_exploration_steps(counting_env_fn, tmp_path):
    settings = {**SMALL_POLICY, "history_unit_scale": True, "history_scale_bound": 2.0, "history_scale_fixed": True}
    model = make_model(counting_env_fn, n_envs=2, policy_kwargs=settings, learning_starts=32, batch_size=32)
    scale = model.policy.history_scale
    assert scale.fixed and scale.bound == 2.0 and not scale.fitted
    rng = np.random.default_rng(0)
    stored = []
    for _ in range(150):
        obs = rng.normal(size=(2, 3)) * [0.5, 20.0, 1.0]
        add(model, obs, obs, rng.uniform(-1, 1, size=(2, 2)), [0.0, 0.0], [False, False])
        stored.append(obs)
    # Every stored step of both envs, slot-major, as the samples are normalised (no VecNormalize here)
    stored = np.concatenate(stored)
    np.testing.assert_allclose(model.replay_buffer.stored_observations().numpy(), stored, rtol=1e-6)
    model.train(gradient_steps=3, batch_size=32)
    assert scale.count.item() == 300
    np.testing.assert_allclose(scale.mean.numpy(), stored.mean(axis=0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(scale.var.numpy(), stored.var(axis=0), rtol=1e-4)
    divisor = scale.scale().clone()
    assert divisor[0].item() == 1.0 and divisor[2].item() == 1.0 and divisor[1].item() > 5.0
    # Later steps, however large, change nothing: the scale stays the one fitted when training started
    for _ in range(20):
        obs = 100.0 * rng.normal(size=(2, 3))
        add(model, obs, obs, rng.uniform(-1, 1, size=(2, 2)), [0.0, 0.0], [False, False])
    model.train(gradient_steps=3, batch_size=32)
    assert scale.count.item() == 300 and th.equal(scale.scale(), divisor)

    # Saved and loaded exactly: the statistics, the bound, the fixed mode, and predict reads them alike
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    loaded_scale = loaded.policy.history_scale
    assert loaded_scale.fixed and loaded_scale.bound == 2.0 and th.equal(loaded_scale.scale(), divisor)
    assert loaded.policy.critic.features_extractor.history_scale is loaded_scale
    observations = 20.0 * rng.normal(size=(2, 3)).astype(np.float32)
    state = None
    for _ in range(3):
        action, state = model.predict(observations, state=state, deterministic=True)
    loaded_state = None
    for _ in range(3):
        loaded_action, loaded_state = loaded.predict(observations, state=loaded_state, deterministic=True)
    np.testing.assert_array_equal(action, loaded_action)
    # Training on after the load keeps the fitted scale
    loaded.set_logger(Logger(None, []))
    loaded.replay_buffer = model.replay_buffer
    loaded.train(gradient_steps=2, batch_size=32)
    assert loaded_scale.count.item() == 300 and th.equal(loaded_scale.scale(), divisor)


def test_a_fixed_unit_scale_waits_for_a_batch_of_stored_steps(counting_env_fn):
    # SB3's learning_starts=100 below batch_size=256, here 10 below 64: the default scale is fitted once the buffer
    # holds a batch
    model = make_model(counting_env_fn, n_envs=2, learning_starts=10, batch_size=64)
    scale = model.policy.history_scale
    assert scale.fixed and scale.bound == 2.0
    rng = np.random.default_rng(0)
    stored = []
    for steps in (10, 21, 1):
        for _ in range(steps):
            obs = rng.normal(size=(2, 3)) * [0.5, 20.0, 1.0]
            add(model, obs, obs, rng.uniform(-1, 1, size=(2, 2)), [0.0, 0.0], [False, False])
            stored.append(obs)
        model.train(gradient_steps=1, batch_size=64)
        if len(stored) * 2 < 64:
            # 20 and 62 stored steps: not fitted, and the GRU reads the observations as they are
            assert not scale.fitted and th.equal(scale.scale(), th.ones(3))
    # At 64 stored steps, fitted on all of them
    assert scale.count.item() == 64
    np.testing.assert_allclose(scale.mean.numpy(), np.concatenate(stored).mean(axis=0), rtol=1e-4, atol=1e-5)
    assert scale.scale()[1].item() > 5.0


def test_stored_observations_are_normalised_as_the_samples(counting_env_fn):
    # A buffer that has wrapped around, with two envs, behind VecNormalize: every slot, normalised by its statistics
    model = make_model(counting_env_fn, n_envs=2)
    env = VecNormalize(model.get_env(), norm_reward=False)
    rng = np.random.default_rng(0)
    buffer = model.replay_buffer
    for _ in range(buffer.buffer_size + 7):
        obs = rng.normal(size=(2, 3)) * [1.0, 10.0, 0.1]
        env.obs_rms.update(obs)
        add(model, obs, obs, rng.uniform(-1, 1, size=(2, 2)), [0.0, 0.0], [False, False])
    assert buffer.full
    stored = buffer.stored_observations(env).numpy()
    assert stored.shape == (buffer.buffer_size * 2, 3) and stored.dtype == np.float32
    expected = env.normalize_obs(buffer.observations.reshape(-1, 3)).astype(np.float32)
    np.testing.assert_allclose(stored, expected, rtol=1e-6)
    batch_inds = np.arange(5)
    samples = buffer.get_samples(batch_inds, np.zeros(5, dtype=int), env)
    np.testing.assert_allclose(samples.observations.numpy(), stored[batch_inds * 2], rtol=1e-6)


@pytest.mark.parametrize("settings", [{"history_scale_bound": 2.0}, {"history_scale_fixed": True}])
def test_unit_scale_settings_need_the_unit_scale(counting_env_fn, settings):
    with pytest.raises(ValueError, match="history_unit_scale=True"):
        make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, **RAW_INPUT, **settings})


@pytest.mark.parametrize(
    "settings, unit_scale",
    [({}, True), ({"history_symlog": True}, False), ({"views": ("present", "future")}, False)],
    ids=["default", "symlog", "no-history"],
)
def test_the_default_unit_scale_stands_aside_where_the_gru_reads_no_raw_input(counting_env_fn, settings, unit_scale):
    # On by default wherever the GRU reads the observations as they are; symlog or a policy without the history view
    # build with no scale and no error, and the resolved options are what the model saves
    model = make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, **settings})
    policy = model.policy
    assert policy.history_unit_scale is unit_scale and (policy.history_scale is not None) is unit_scale
    saved = policy._get_constructor_parameters()
    expected = (True, 2.0, True) if unit_scale else (False, None, None)
    assert (saved["history_unit_scale"], saved["history_scale_bound"], saved["history_scale_fixed"]) == expected
    # The policy alone, rebuilt from its saved parameters, reads the window as the original does
    rebuilt = type(policy)(**saved)
    assert rebuilt.history_unit_scale is unit_scale and (rebuilt.history_scale is not None) is unit_scale
    if unit_scale:
        assert rebuilt.history_scale.bound == 2.0 and rebuilt.history_scale.fixed


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"history_unit_scale": True, "views": ("present", "future")}, "no 'history'"),
        ({"history_unit_scale": True, "history_symlog": True}, "pick one"),
    ],
)
def test_history_unit_scale_needs_a_history_view_and_no_symlog(counting_env_fn, settings, message):
    with pytest.raises(ValueError, match=message):
        make_model(counting_env_fn, policy_kwargs={**SMALL_POLICY, **settings})


@pytest.mark.parametrize("future_action", [False, True])
def test_future_symlog_compresses_only_the_next_observation(counting_env_fn, future_action, monkeypatch, tmp_path):
    # The actor's own encoder, so that its head's loss (without future_action) reads the targets too
    settings = {**SMALL_POLICY, "future_action": future_action, "share_features_extractor": False}
    model = make_model(counting_env_fn, policy_kwargs={**settings, "future_symlog": True}, learning_rate=3e-3)
    next_observations, rewards = 50 * th.randn(64, 3), 20 * th.randn(64, 1)
    targets = model.policy.future_targets(next_observations, rewards, update=True)
    th.testing.assert_close(targets[0], th.sign(next_observations) * th.log1p(next_observations.abs()))
    assert targets[1] is rewards

    # train() fits the head to these targets: stored next observations far from unit scale, rewards as they are
    rng = np.random.default_rng(0)
    stored_next, stored_rewards = [], []
    for _ in range(200):
        obs, action = rng.normal(size=3), rng.uniform(-1, 1, size=2)
        stored_next.append(50 * obs + 10)
        stored_rewards.append(20 * action[0] + 5)
        add(model, obs, stored_next[-1], action, stored_rewards[-1], True)
    seen = []

    def recording_loss(prediction: th.Tensor, next_observations: th.Tensor, rewards: th.Tensor) -> th.Tensor:
        seen.append((next_observations.detach(), rewards.detach()))
        return future_loss(prediction, next_observations, rewards)

    monkeypatch.setattr("sb3_mvrl.common.off_policy.future_loss", recording_loss)
    model.train(gradient_steps=4, batch_size=32)
    # The critic's head at each step, and the actor's action-free head at each actor update (policy_delay=2)
    assert len(seen) == 4 + (0 if future_action else 2)
    stored_next_t = th.as_tensor(np.array(stored_next), dtype=th.float32)
    for seen_next, seen_rewards in seen:
        # Each target row is symlog of a stored next observation: undone, it is that observation
        restored = th.sign(seen_next) * th.expm1(seen_next.abs())
        nearest = stored_next_t[th.cdist(restored, stored_next_t).argmin(dim=1)]
        th.testing.assert_close(restored, nearest, rtol=1e-4, atol=1e-4)
        assert seen_next.abs().max() <= np.log1p(np.abs(stored_next).max()) + 1e-5
        assert set(np.round(seen_rewards.flatten().numpy(), 3)) <= set(np.round(np.array(stored_rewards, dtype=np.float32), 3))
    monkeypatch.undo()
    model.replay_buffer.reset()
    assert_future_loss_trains_the_head(model, factor=0.5 if future_action else 0.7)

    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    assert loaded.policy.future_symlog and loaded.policy.future_norm is None
    assert not make_model(counting_env_fn, policy_kwargs=settings).policy.future_symlog


def test_future_target_norm_holds_the_statistics_of_every_batch():
    rng = np.random.default_rng(0)
    # Scales as far apart as a joint angle, a joint velocity and a reward
    batches = [rng.normal(loc=[0.0, 5.0, -3.0], scale=[0.01, 1.0, 30.0], size=(n, 3)) for n in (1, 7, 64, 256)]
    norm = FutureTargetNorm(3)
    for batch in batches:
        norm.update(th.as_tensor(batch, dtype=th.float32))
    everything = np.concatenate(batches)
    assert norm.count.item() == len(everything)
    np.testing.assert_allclose(norm.mean.numpy(), everything.mean(axis=0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), everything.var(axis=0), rtol=1e-4)
    standardised = norm(th.as_tensor(everything, dtype=th.float32)).numpy()
    np.testing.assert_allclose(standardised.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(standardised.std(axis=0), 1.0, rtol=1e-3)
    # Any float dtype in, the same dtype out
    assert norm(th.as_tensor(everything)).dtype == th.float64

    # A dimension constant until now (a sparse reward) gives a bounded target when it first changes
    sparse = FutureTargetNorm(1)
    sparse.update(th.zeros(256, 1))
    assert sparse(th.ones(1, 1)).item() == sparse.clip == 10.0


def test_train_fits_the_heads_to_standardised_targets(counting_env_fn, monkeypatch):
    settings = {**SMALL_POLICY, "normalize_future": True, "share_features_extractor": False}
    model = make_model(counting_env_fn, policy_kwargs=settings)
    rng = np.random.default_rng(0)
    for _ in range(300):
        obs, action = rng.normal(size=3), rng.uniform(-1, 1, size=2)
        # Targets far from unit scale, as the joint velocities of a MuJoCo body are
        add(model, obs, 50 * obs + 10, action, 20 * action[0] + 5, True)
    seen = []

    def recording_loss(prediction: th.Tensor, next_observations: th.Tensor, rewards: th.Tensor) -> th.Tensor:
        seen.append(th.cat([next_observations, rewards], dim=1).detach())
        return future_loss(prediction, next_observations, rewards)

    monkeypatch.setattr("sb3_mvrl.common.off_policy.future_loss", recording_loss)
    model.train(gradient_steps=20, batch_size=64)
    # The critic's head at every step and the actor's own head at every actor update (policy_delay=2)
    assert len(seen) == 20 + 10
    late = th.cat(seen[-10:])
    assert late.mean(dim=0).abs().max() < 0.5 and (late.std(dim=0) - 1).abs().max() < 0.3


@pytest.mark.parametrize("future_action", [False, True])
def test_normalize_future_standardises_the_targets(counting_env_fn, future_action, tmp_path):
    settings = {**SMALL_POLICY, "future_action": future_action}
    model = make_model(counting_env_fn, policy_kwargs={**settings, "normalize_future": True}, learning_rate=3e-3)
    plain = make_model(counting_env_fn, policy_kwargs=settings)
    next_observations, rewards = th.randn(64, 3), th.randn(64, 1)
    # Without it the targets are the raw next observation and reward
    assert plain.policy.future_norm is None
    th.testing.assert_close(plain.policy.future_targets(next_observations, rewards), (next_observations, rewards))
    # With it the targets do not depend on the units of the observation and the reward
    other = make_model(counting_env_fn, policy_kwargs={**settings, "normalize_future": True})
    th.testing.assert_close(
        model.policy.future_targets(next_observations, rewards, update=True),
        other.policy.future_targets(100 * next_observations + 5, 0.01 * rewards - 2, update=True),
        rtol=1e-4,
        atol=1e-4,
    )

    # train() merges each batch into the statistics, once per gradient step, and the head learns the standardised
    # targets (without the action, the reward and a third of the next observation are unpredictable here)
    model.policy.future_norm.count.zero_()
    assert_future_loss_trains_the_head(model, factor=0.5 if future_action else 0.7)
    assert model.policy.future_norm.count.item() == 300 + 300 * 64

    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", env=model.get_env())
    assert loaded.policy.normalize_future and loaded.policy.future_norm is not None
    for name in ("mean", "var", "count"):
        assert th.equal(getattr(loaded.policy.future_norm, name), getattr(model.policy.future_norm, name)), name
