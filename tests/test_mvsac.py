"""MVSAC: SAC's updates on the multi-view policy; the tests that hold for MVRL too are shared with it."""

import argparse
import inspect
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from conftest import TINY_POLICY, assert_zoo_entry_reached
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl import MVRL, MVSAC, MultiViewSACPolicy
from sb3_mvrl.common import defaults
from sb3_mvrl.common.policies import POLICY_OPTIONS, MultiViewBasePolicy
from sb3_mvrl.mvrl.policies import VIEWS, MultiViewPolicy

ALGOS = [MVRL, MVSAC]
ROOT = Path(__file__).resolve().parents[1]
# Tiny networks, a short window and small batches: tests of behaviour, not of learning (except the learning check)
TINY = dict(learning_starts=30, batch_size=16, buffer_size=1_000, history_length=4, policy_kwargs=TINY_POLICY, device="cpu")


@pytest.fixture(autouse=True)
def _one_thread():
    # Tiny networks: more threads only contend for the cores
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


def tiny(algo, env="Pendulum-v1", **kwargs):
    return algo("MlpMultiViewPolicy", env, **{**TINY, **kwargs})


class RecallEnv(gym.Env):
    """
    A cue of -1 or 1 is shown at the first step only; the reward of each of the 3 later steps is minus the squared
    distance of the action from the cue. A memoryless policy cannot do better than -3 per episode (action 0); one
    that remembers the cue gets 0.
    """

    observation_space = spaces.Box(-1, 1, (2,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cue, self.t = float(self.np_random.choice([-1.0, 1.0])), 0
        return np.array([self.cue, 1.0], dtype=np.float32), {}

    def step(self, action):
        reward = -float((action[0] - self.cue) ** 2) if self.t > 0 else 0.0
        self.t += 1
        return np.zeros(2, dtype=np.float32), reward, False, self.t >= 4, {}


def recall_return(algo, views, budget: int) -> float:
    policy_kwargs = dict(net_arch=[32], history_hidden_size=16, present_dim=16, future_dim=8, views=views)
    model = algo(
        "MlpMultiViewPolicy",
        make_vec_env(RecallEnv, n_envs=1, seed=0),
        history_length=4,
        gamma=0.5,
        learning_rate=3e-3,
        learning_starts=100,
        batch_size=64,
        policy_kwargs=policy_kwargs,
        seed=0,
        device="cpu",
    )
    model.learn(budget)
    return evaluate_policy(model, make_vec_env(RecallEnv, n_envs=1, seed=1), n_eval_episodes=20)[0]


def test_mvsac_learns_a_task_that_needs_memory_and_fails_without_history():
    # Deterministic evaluation: memoryless at best -3, the cue remembered 0
    assert recall_return(MVSAC, VIEWS, 800) > -1.0
    assert recall_return(MVSAC, ("present", "future"), 800) < -2.0


def parameters_after_training(algo, seed: int, **kwargs) -> list[th.Tensor]:
    model = tiny(algo, make_vec_env("Pendulum-v1", n_envs=2), seed=seed, **kwargs)
    model.learn(100)
    # The clustering case clusters (every 40 steps, 2 envs: at least twice), or it repeats the plain case
    assert model._n_clusterings >= (2 if kwargs.get("cluster_freq") else 0)
    return [p.detach().clone() for p in model.policy.parameters()]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("kwargs", [{}, dict(cluster_freq=40, cluster_sample_ratio=0.5)])
def test_same_seed_same_parameters_with_two_envs(algo, kwargs):
    first, second, other = (parameters_after_training(algo, seed, **kwargs) for seed in (7, 7, 8))
    assert all(th.equal(a, b) for a, b in zip(first, second, strict=True))
    assert not all(th.equal(a, b) for a, b in zip(first, other, strict=True))


def test_callbacks_vecnormalize_tensorboard(tmp_path):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0))
    eval_env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=1), training=False, norm_reward=False)
    eval_callback = EvalCallback(eval_env, eval_freq=40, n_eval_episodes=1, log_path=str(tmp_path / "eval"), verbose=0)
    checkpoint = CheckpointCallback(save_freq=40, save_path=str(tmp_path / "ckpt"), name_prefix="mvsac")
    model = tiny(MVSAC, env, train_freq=(2, "step"), gradient_steps=3, tensorboard_log=str(tmp_path / "tb"), seed=0)
    model.learn(160, callback=[eval_callback, checkpoint], progress_bar=True)
    # 2 envs, 2 steps per rollout, 3 gradient steps after each rollout once learning started
    assert model._n_updates == 3 * len(range(32, 161, 4))
    np.testing.assert_array_equal(np.load(tmp_path / "eval" / "evaluations.npz")["timesteps"], [80, 160])
    assert sorted(os.listdir(tmp_path / "ckpt")) == ["mvsac_160_steps.zip", "mvsac_80_steps.zip"]
    assert [f for _, _, files in os.walk(tmp_path / "tb") for f in files if f.startswith("events.out")]
    # No episode ended (Pendulum's last 200 steps), so nothing was dumped: the last train() call's values are there
    for name in ("actor_loss", "critic_loss", "future_loss", "ent_coef", "ent_coef_loss"):
        assert f"train/{name}" in model.logger.name_to_value, name


@pytest.mark.parametrize("ent_coef", ["auto_0.5", 0.05])
def test_save_load_is_exact(tmp_path, ent_coef):
    model = tiny(MVSAC, make_vec_env("Pendulum-v1", n_envs=2, seed=0), ent_coef=ent_coef, seed=0)
    model.learn(80)
    model.save(tmp_path / "model")
    loaded = MVSAC.load(tmp_path / "model", env=make_vec_env("Pendulum-v1", n_envs=2, seed=0))
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name
    for name in ("actor", "critic"):
        saved, restored = getattr(model, name).optimizer.state_dict(), getattr(loaded, name).optimizer.state_dict()
        for key in saved["state"]:
            for field in saved["state"][key]:
                assert th.equal(saved["state"][key][field], restored["state"][key][field]), (name, key, field)
    assert loaded.target_entropy == model.target_entropy == -1.0
    if isinstance(ent_coef, str):
        assert th.equal(loaded.log_ent_coef, model.log_ent_coef) and loaded.log_ent_coef.requires_grad
        # The loaded optimizer steps the loaded coefficient, from the saved moments
        assert loaded.ent_coef_optimizer.param_groups[0]["params"][0] is loaded.log_ent_coef
        saved, restored = model.ent_coef_optimizer.state_dict(), loaded.ent_coef_optimizer.state_dict()
        for field in saved["state"][0]:
            assert th.equal(saved["state"][0][field], restored["state"][0][field])
    else:
        assert loaded.ent_coef_optimizer is None and loaded.ent_coef_tensor.item() == pytest.approx(0.05)
    # The training windows are saved with the model
    for a, b in zip(model._history, loaded._history, strict=True):
        np.testing.assert_array_equal(a, b)
    obs = np.zeros((2, 3), dtype=np.float32)
    expected = model.predict(obs, state=model._history, deterministic=True)
    actual = loaded.predict(obs, state=loaded._history, deterministic=True)
    np.testing.assert_array_equal(expected[0], actual[0])
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == model.num_timesteps + 40


@pytest.mark.parametrize("algo", ALGOS)
def test_predict_state_is_the_window_that_training_sees(algo):
    # Pendulum's episodes last 200 steps: no episode ends in these 60 steps, so the windows run on
    model = tiny(algo, make_vec_env("Pendulum-v1", n_envs=2, seed=0), seed=0)
    model.learn(60)
    buffer = model.replay_buffer
    newest = np.full(2, buffer.pos - 1)
    data = buffer.get_samples(newest, np.arange(2))
    # What the policy acts on next in training is the stored transitions' next windows
    for name, training in zip(("observations", "actions", "mask"), model._history, strict=True):
        np.testing.assert_array_equal(getattr(data, f"next_history_{name}").numpy(), training)
    # predict takes those windows as its state and acts as the actor does on the features that training computes
    action, state = model.predict(data.next_observations.numpy(), state=model._history, deterministic=True)
    policy = model.policy
    with th.no_grad():
        features = policy.actor_features(
            data.next_observations, data.next_history_observations, data.next_history_actions, data.next_history_mask
        )
        expected = policy._actor_action(features, deterministic=True)
    np.testing.assert_allclose(policy.scale_action(action), expected.numpy(), rtol=1e-5, atol=1e-6)
    # The state it returns is the window one step on
    np.testing.assert_array_equal(state[0][:, :-1], model._history.observations[:, 1:])
    np.testing.assert_array_equal(state[0][:, -1], data.next_observations.numpy())


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("share", [True, False])
def test_actor_loss_leaves_the_shared_encoder_without_gradient(algo, share):
    policy_kwargs = {**TINY_POLICY, "share_features_extractor": share}
    model = tiny(algo, learning_starts=10**9, policy_kwargs=policy_kwargs, seed=0)
    model.learn(40)
    data = model.replay_buffer.sample(16)
    losses = {name: [] for name in model._loss_names}
    extra = (th.exp(model.log_ent_coef.detach()),) if algo is MVSAC else ()

    def actor_loss(critic_features: th.Tensor, actor_features: th.Tensor) -> th.Tensor:
        # As each algorithm's _train_step computes it (MVSAC's on a sample of the actor's actions)
        if algo is MVRL:
            return model._actor_loss(critic_features, actor_features)
        actions, log_prob = model.actor.action_log_prob(actor_features)
        return model._actor_loss(critic_features, actions, log_prob.reshape(-1, 1), *extra)

    critic_encoder = list(model.critic.features_extractor.parameters())
    # The actor loss alone, on the features as the training step hands them on (the critic step's, and the actor's
    # from them), with a backward pass over every parameter: nothing of it reaches the critic's encoder
    features, _ = model._critic_step(data, model._target_q_values(data, *extra), losses)
    model.policy.zero_grad(set_to_none=True)
    actor_features = model._actor_features(data, features)
    actor_loss(features, actor_features).backward()
    assert all(p.grad is None or not p.grad.any() for p in critic_encoder)
    # ... while the actor's MLP (and its own encoder, unshared) gets one
    head = [p for name, p in model.actor.named_parameters() if not name.startswith("features_extractor")]
    assert any(p.grad is not None and p.grad.any() for p in head)
    if not share:
        assert any(p.grad is not None and p.grad.any() for p in model.actor.features_extractor.parameters())
    # A whole update: the critic step's gradients on the encoder are what its optimizer steps on, and the actor
    # step leaves every gradient of the critic as the critic step left it
    model.policy.zero_grad(set_to_none=True)
    critic_features, future_targets = model._critic_step(data, model._target_q_values(data, *extra), losses)
    after_critic = [None if p.grad is None else p.grad.clone() for p in model.critic.parameters()]
    assert any(g is not None and g.any() for g in after_critic[: len(critic_encoder)])
    actor_features = model._actor_features(data, critic_features)
    model._actor_step(actor_features, actor_loss(critic_features, actor_features), future_targets, losses)
    for before, parameter in zip(after_critic, model.critic.parameters(), strict=True):
        assert (before is None and parameter.grad is None) or th.equal(before, parameter.grad)


@pytest.mark.parametrize(
    "ent_coef, learned, initial", [("auto", True, 1.0), ("auto_0.1", True, 0.1), (0.05, False, 0.05), ("0.05", False, 0.05)]
)
def test_ent_coef_forms(ent_coef, learned, initial):
    model = tiny(MVSAC, ent_coef=ent_coef, seed=0)
    if learned:
        assert model.log_ent_coef.exp().item() == pytest.approx(initial)
        assert model.ent_coef_optimizer is not None
    else:
        assert model.log_ent_coef is None and model.ent_coef_optimizer is None
    model.learn(60)
    logged = model.logger.name_to_value
    if learned:
        assert model.log_ent_coef.exp().item() != pytest.approx(initial)
        assert "train/ent_coef_loss" in logged
    else:
        assert model.ent_coef_tensor.item() == pytest.approx(initial)
        assert logged["train/ent_coef"] == pytest.approx(initial) and "train/ent_coef_loss" not in logged
    # The learned coefficient's optimizer follows the learning-rate schedule, as the others do
    if learned:
        assert model.ent_coef_optimizer.param_groups[0]["lr"] == model.lr_schedule(model._current_progress_remaining)


def test_target_entropy_defaults_to_minus_the_action_dimension():
    env = gym.make("Pendulum-v1")
    assert tiny(MVSAC, env).target_entropy == -1.0
    assert tiny(MVSAC, env, target_entropy=-0.5).target_entropy == -0.5
    # As text too, as SB3's float() reads it (a value from a config file or a command line)
    assert tiny(MVSAC, env, target_entropy="-0.5").target_entropy == -0.5


def test_targets_are_the_critics_and_move_every_target_update_interval():
    model = tiny(MVSAC, learning_starts=10**9, target_update_interval=2, tau=0.1, seed=0)
    model.learn(40)
    assert not hasattr(model.policy, "actor_target")
    targets, online = list(model.critic_target.parameters()), list(model.critic.parameters())
    for update in range(1, 5):
        before = [p.detach().clone() for p in targets]
        model.train(gradient_steps=1, batch_size=16)
        if update % 2:
            assert all(th.equal(a, b) for a, b in zip(before, targets, strict=True)), update
        else:
            for old, new, source in zip(before, targets, online, strict=True):
                th.testing.assert_close(new, old + 0.1 * (source.detach() - old))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ent_coef": "auto_x"}, "the initial value after 'auto_' must be a positive number"),
        ({"ent_coef": "auto_0"}, "the initial value after 'auto_' must be a positive number"),
        ({"ent_coef": "manual"}, "ent_coef must be 'auto', 'auto_<initial value>'"),
        ({"ent_coef": -0.1}, "ent_coef must be 'auto', 'auto_<initial value>'"),
        ({"target_entropy": "high"}, "target_entropy must be 'auto'"),
        ({"target_entropy": None}, "target_entropy must be 'auto'"),
        ({"use_sde": True}, "Pass use_sde=False"),
        ({"ent_coef": "autox"}, "ent_coef must be 'auto', 'auto_<initial value>'"),
        ({"ent_coef": "-0.1"}, "ent_coef must be 'auto', 'auto_<initial value>'"),
        ({"target_entropy": "nan"}, "target_entropy must be 'auto'"),
        # SAC's other gSDE options: accepted at SB3's defaults (test below), refused otherwise
        ({"sde_sample_freq": 4}, "does not support gSDE \\(sde_sample_freq=4\\).*Pass sde_sample_freq=-1"),
        ({"use_sde_at_warmup": True}, "does not support gSDE \\(use_sde_at_warmup=True\\).*Pass use_sde_at_warmup=False"),
        ({"target_update_interval": 0}, "target_update_interval must be at least 1"),
    ],
)
def test_bad_sac_inputs_raise_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tiny(MVSAC, **kwargs)


def test_sac_settings_at_sb3_defaults_are_accepted():
    model = tiny(MVSAC, sde_sample_freq=-1, use_sde_at_warmup=False, use_sde=False)
    assert (model.sde_sample_freq, model.use_sde_at_warmup, model.use_sde) == (-1, False, False)


@pytest.mark.parametrize(
    "algo, policy, expected",
    [(MVSAC, MultiViewPolicy, "MultiViewSACPolicy"), (MVRL, MultiViewSACPolicy, "MultiViewPolicy")],
)
def test_the_other_algorithms_policy_is_refused_at_construction(algo, policy, expected):
    # sb3_mvrl.MlpMultiViewPolicy is MVRL's: with MVSAC it failed only at the first gradient step
    with pytest.raises(
        ValueError, match=rf"^{algo.__name__} needs a policy of class {expected} or a subclass, got .*{policy.__name__}.*"
    ) as error:
        algo(policy, "Pendulum-v1", **TINY)
    assert 'pass "MlpMultiViewPolicy"' in str(error.value) and f"sb3_mvrl.{expected}" in str(error.value)
    # A subclass of the right one is fine
    subclass = type("Custom", (algo.policy_aliases["MlpMultiViewPolicy"],), {})
    assert isinstance(algo(subclass, "Pendulum-v1", **TINY).policy, subclass)


@pytest.mark.parametrize("algo", ALGOS)
def test_a_deferred_setup_builds_the_model_that_construction_builds(algo):
    # SB3's pattern for subclasses (DDPG on TD3): construct without setting up, then _setup_model()
    deferred = tiny(algo, seed=0, _init_setup_model=False)
    deferred._setup_model()
    built = tiny(algo, seed=0)
    assert deferred.policy_defaults_version == built.policy_defaults_version == defaults.POLICY_DEFAULTS_VERSION
    assert deferred.policy_kwargs == built.policy_kwargs
    for a, b in zip(deferred.policy.state_dict().values(), built.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"history_length": 0}, "history_length must be at least 1"),
        ({"optimize_memory_usage": True}, "optimize_memory_usage=False"),
        ({"cluster_sample_ratio": 1.5}, "cluster_sample_ratio must be in"),
        ({"future_coef": -1.0}, "future_coef must be non-negative"),
        ({"policy_kwargs": {"history_length": 3}}, "set it once"),
        ({"policy_kwargs": {"views": ("past",)}}, "views must be distinct names"),
        ({"history_learning_rate": 0.0}, "history_learning_rate must be positive"),
        # Sizes that would pass a comparison and fail later, inside numpy or torch, or build zero-width layers
        ({"history_length": 2.5}, "history_length must be at least 1 \\(an int\\), got 2.5"),
        ({"history_length": True}, "history_length must be at least 1 \\(an int\\), got True"),
        ({"policy_kwargs": {"present_dim": 0}}, "present_dim must be at least 1"),
        ({"policy_kwargs": {"future_dim": 0}}, "future_dim must be at least 1"),
        ({"policy_kwargs": {"history_hidden_size": 8.0}}, "history_hidden_size must be at least 1"),
        ({"policy_kwargs": {"net_arch": {"pi": [8]}}}, "a dict with the keys 'pi' \\(actor\\)"),
        ({"policy_kwargs": {"net_arch": (8, 8)}}, "e.g. net_arch=\\[256, 256\\]"),
        ({"policy_kwargs": {"net_arch": {"pi": [8], "qf": 8}}}, "net_arch's 'qf' must be a list"),
        ({"policy_kwargs": {"net_arch": [64, 0]}}, "each width in net_arch's 'pi' must be at least 1"),
    ],
)
def test_bad_shared_inputs_raise_at_construction(algo, kwargs, match):
    with pytest.raises(ValueError, match=match):
        tiny(algo, **kwargs)


@pytest.mark.parametrize("algo", ALGOS)
def test_options_after_learning_rate_are_keyword_only(algo):
    # TD3's and SAC's order (buffer_size, learning_starts) would otherwise fill history_learning_rate and buffer_size
    with pytest.raises(TypeError, match="positional argument"):
        algo("MlpMultiViewPolicy", "Pendulum-v1", 1e-3, 100_000, 100)
    assert algo("MlpMultiViewPolicy", "Pendulum-v1", 1e-3, **TINY).learning_rate == 1e-3


VIEW_SETS = [VIEWS, VIEWS[:2], ("history", "future"), ("present", "future"), ("history",), ("present",)]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("views", VIEW_SETS)
def test_every_views_ablation_builds_and_trains(algo, views):
    model = tiny(algo, learning_starts=20, policy_kwargs={**TINY_POLICY, "views": views}, seed=0)
    before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(22)
    assert model.policy.views == views and model._n_updates == 2
    assert any(not th.equal(a, b) for a, b in zip(before, model.critic.parameters(), strict=True))


def test_history_learning_rate_reaches_the_history_groups():
    model = tiny(MVSAC, history_learning_rate=1e-5, learning_starts=20, seed=0)
    model.learn(22)
    # The shared encoder is the critic's: the actor's optimizer holds its own layers only, the critic's the history group
    assert [(group.get("name"), group["lr"]) for group in model.actor.optimizer.param_groups] == [(None, 3e-4)]
    assert [(group.get("name"), group["lr"]) for group in model.critic.optimizer.param_groups] == [
        (None, 3e-4),
        ("history", 1e-5),
    ]


def test_policy_options_have_one_home(tmp_path):
    signature = inspect.signature(MultiViewBasePolicy.__init__).parameters
    fixed = {"self", "observation_space", "action_space", "lr_schedule", "optimizer_class", "optimizer_kwargs"}
    # normalize_images and use_sde are SB3's, accepted and never saved (images and gSDE are not supported)
    assert set(signature) - fixed - {"normalize_images", "use_sde"} == set(POLICY_OPTIONS)
    # Two sets of options, since some exclude others (symlog or unit scale, normalised or symlog targets, views without
    # 'present' or future_trains_present=False): between them every option takes a value other than its default, and
    # each must come back from save and load as it was passed
    common = dict(
        net_arch=[8, 8],
        activation_fn=th.nn.Tanh,
        history_hidden_size=6,
        history_chunk_size=2,
        history_grad_steps=3,
        present_dim=5,
        future_dim=7,
        future_action=True,
        future_features=False,
        history_gain=0.5,
        share_features_extractor=False,
        n_critics=3,
    )
    unit_scale = dict(
        common,
        views=("history", "future"),
        history_unit_scale=True,
        history_scale_bound=1.5,
        history_scale_fixed=False,
        normalize_future=True,
    )
    symlog = dict(common, history_symlog=True, history_unit_scale=False, future_symlog=True, future_trains_present=False)
    option_sets = (unit_scale, symlog)
    assert set().union(*option_sets) | {"history_length"} == set(POLICY_OPTIONS)
    for name in set().union(*option_sets):
        assert any(name in options and options[name] != signature[name].default for options in option_sets), name
    for options in option_sets:
        for algo, policy_class in ((MVRL, MultiViewPolicy), (MVSAC, MultiViewSACPolicy)):
            model = tiny(algo, policy_kwargs=options)
            assert isinstance(model.policy, policy_class)
            model.save(tmp_path / algo.__name__)
            loaded = algo.load(tmp_path / algo.__name__).policy
            for name, value in options.items():
                assert getattr(loaded, name) == value, name
            for name in POLICY_OPTIONS:
                assert getattr(loaded, name) == getattr(model.policy, name), name
            assert loaded.history_length == 4


def test_predict_is_stochastic_unless_deterministic():
    model = tiny(MVSAC, seed=0)
    obs = np.zeros((1, 3), dtype=np.float32)
    samples = {float(model.predict(obs)[0][0, 0]) for _ in range(5)}
    assert len(samples) > 1
    assert len({float(model.predict(obs, deterministic=True)[0][0, 0]) for _ in range(3)}) == 1


def test_zoo_file_covers_every_mvrl_entry_with_sac_settings():
    def load(name):
        with open(ROOT / "hyperparams" / f"{name}.yml") as file:
            return yaml.safe_load(file)

    mvsac, mvrl, sac = load("mvsac"), load("mvrl"), load("sac")
    assert set(mvsac) == set(mvrl)
    for env_id, entry in mvsac.items():
        assert entry["policy"] == "MlpMultiViewPolicy"
        assert entry["n_timesteps"] == mvrl[env_id]["n_timesteps"]
        for name in ("gamma", "learning_rate", "learning_starts", "buffer_size"):
            assert entry.get(name) == sac.get(env_id, sac["HalfCheetah-v5"]).get(name), (env_id, name)
        # Clustering, if turned on, runs at least 5 times within the budget
        assert entry["n_timesteps"] // entry.get("cluster_freq", 100_000) >= 5
    assert (ROOT / "sb3_mvrl" / "zoo" / "hyperparams" / "mvsac.yml").is_file()


@pytest.mark.parametrize("env_id", ["PendulumNoVel-v1", "HalfCheetahNoVel-v5", "MountainCarContinuous-v0"])
def test_zoo_entry_builds_and_the_sampler_builds_mvsac(env_id, tmp_path):
    import optuna
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    import sb3_mvrl.zoo  # noqa: F401  (our files become the default)

    manager = ExperimentManager(
        argparse.Namespace(), "mvsac", env_id, str(tmp_path), n_timesteps=1, eval_freq=-1, hyperparams={"buffer_size": 10}
    )
    assert manager.config == str(ROOT / "hyperparams" / "mvsac.yml")
    model, _ = manager.setup_experiment()
    assert isinstance(model, ALGOS["mvsac"]) and ALGOS["mvsac"] is MVSAC
    entries = yaml.safe_load((ROOT / "hyperparams" / "mvsac.yml").read_text())
    assert_zoo_entry_reached(model, entries.get(env_id, entries.get("default")))
    model.learn(1)
    model.get_env().close()
    if env_id == "PendulumNoVel-v1":
        trial = optuna.create_study().ask()
        kwargs = HYPERPARAMS_SAMPLER["mvsac"](trial, 1, 1, {})
        sampled = MVSAC("MlpMultiViewPolicy", "Pendulum-v1", buffer_size=10, device="cpu", **kwargs)
        assert sampled.history_length == kwargs["history_length"] and sampled.batch_size == kwargs["batch_size"]
        assert sampled.gamma == pytest.approx(trial.user_attrs["gamma"]) and sampled.tau == kwargs["tau"]
        for name, value in kwargs["policy_kwargs"].items():
            assert getattr(sampled.policy, name) == value, name


@pytest.mark.parametrize("algo", ALGOS)
def test_policy_kwargs_that_sb3_sac_has_written_into_are_accepted(algo):
    # Comparing SAC with MVSAC from one dict: SB3's SAC writes use_sde into it
    policy_kwargs = {"net_arch": [16]}
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs, buffer_size=10, device="cpu")
    assert policy_kwargs == {"net_arch": [16], "use_sde": False}
    model = algo("MlpMultiViewPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs, buffer_size=10, device="cpu")
    assert model.policy.net_arch == [16]
    # gSDE itself is refused by the policy as MVSAC refuses it, naming what to pass
    name = type(model.policy).__name__
    with pytest.raises(ValueError, match=rf"^{name} does not support gSDE \(use_sde=True\): .*\. Pass use_sde=False\.$"):
        algo("MlpMultiViewPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [16], "use_sde": True}, buffer_size=10)


class MatrixActionEnv(gym.Env):
    """Actions of shape (2, 2): the reward is minus the squared distance of the action from a fixed matrix."""

    observation_space = spaces.Box(-np.inf, np.inf, (3,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2, 2), dtype=np.float32)
    target = np.array([[0.5, -0.5], [0.0, 0.25]], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.normal(size=3).astype(np.float32), {}

    def step(self, action):
        assert action.shape == (2, 2), action.shape
        self.t += 1
        reward = -float(np.square(action - self.target).sum())
        return self.np_random.normal(size=3).astype(np.float32), reward, False, self.t >= 20, {}


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_envs", [1, 2])
def test_an_action_space_of_any_shape_trains_predicts_saves_and_loads(algo, n_envs, tmp_path):
    env = make_vec_env(MatrixActionEnv, n_envs=n_envs, seed=0)
    model = tiny(algo, env=env, seed=0).learn(300)
    if algo is MVRL:
        # The default exploration noise has the action space's shape (flat before, which failed at the first step)
        noise = model.action_noise if n_envs == 1 else model.action_noise.base_noise
        assert noise._mu.shape == noise._sigma.shape == (2, 2)
    observations = np.random.default_rng(0).normal(size=(8, n_envs, 3)).astype(np.float32)

    def episode(model) -> np.ndarray:
        state, actions = None, []
        for observation in observations:
            action, state = model.predict(observation, state=state, deterministic=True)
            assert action.shape == (n_envs, 2, 2)
            actions.append(action)
        return np.array(actions)

    actions = episode(model)
    single, _ = model.predict(observations[0, 0], deterministic=True)
    assert single.shape == (2, 2)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=env, device="cpu")
    np.testing.assert_array_equal(episode(loaded), actions)
    # and it trains on after the load
    loaded.learn(50, reset_num_timesteps=False)
