"""Exported actors (ONNX, torch.export) act as ``model.predict`` does, and the numpy runner keeps the windows as it does."""

import ast
import json
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import onnx
import pytest
import torch as th
from conftest import TINY_POLICY
from stable_baselines3 import TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize
from test_docs import LEARN_CALL, python_blocks

import sb3_mvrl
from sb3_mvrl import MVRL
from sb3_mvrl.export import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    ObservationNormalization,
    OnnxActor,
    PolicyRunner,
    copy_runner,
    export_onnx,
    export_program,
    load_program,
    make_exportable,
)

ROOT = Path(__file__).resolve().parent.parent
ATOL = 1e-5
# The package's other algorithms on the multi-view policy (MVRL itself is tested on the fixtures below)
OTHER_ALGOS = [
    algo
    for name in sb3_mvrl.__all__
    if isinstance(algo := getattr(sb3_mvrl, name), type) and issubclass(algo, BaseAlgorithm) and algo is not MVRL
]
# Episode lengths of the two envs of a 2-env test: their episodes start at different steps
EPISODE_STEPS = (23, 17)
N_STEPS = 60


@pytest.fixture(autouse=True)
def _single_thread(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    th.set_num_threads(1)
    # MuJoCo writes MUJOCO_LOG.TXT to the working directory
    monkeypatch.chdir(tmp_path)


def _vec_env(env_id: str, n_envs: int) -> DummyVecEnv:
    return DummyVecEnv(
        [lambda steps=steps: gym.make(env_id, max_episode_steps=steps) for steps in EPISODE_STEPS[:n_envs]]  # type: ignore[misc]
    )


def _exported(model: MVRL, env_id: str, vec_normalize: VecNormalize | None, folder: Path) -> dict[str, Any]:
    """The model, its env and its two exports."""
    export_program(model, folder / "policy.pt2")
    return dict(
        model=model,
        env_id=env_id,
        vec_normalize=vec_normalize,
        onnx=export_onnx(model, folder / "policy.onnx"),
        program=folder / "policy.pt2",
    )


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """MVRL on PendulumNoVel-v1, a window of 7 (not a whole number of 5-step chunks), truncated backpropagation."""
    th.set_num_threads(1)
    model = MVRL(
        "MlpMultiViewPolicy",
        "PendulumNoVel-v1",
        history_length=7,
        learning_starts=50,
        buffer_size=1000,
        policy_kwargs=dict(**TINY_POLICY, history_grad_steps=2),
        seed=0,
    )
    model.learn(150)
    return _exported(model, "PendulumNoVel-v1", None, tmp_path_factory.mktemp("pendulum"))


@pytest.fixture(scope="module")
def hopper(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """
    MVRL on HopperNoVel-v5 trained on VecNormalize observations, the GRU's input scaled with a bound below the
    standardised observations' RMS (so that the scale acts), fitted on the exploration steps.
    """
    th.set_num_threads(1)
    env = VecNormalize(_vec_env("HopperNoVel-v5", 1), norm_reward=False)
    model = MVRL(
        "MlpMultiViewPolicy",
        env,
        learning_starts=50,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs=dict(**TINY_POLICY, history_unit_scale=True, history_scale_bound=0.5, history_scale_fixed=True),
        seed=0,
    )
    model.learn(150)
    env.training = False
    return _exported(model, "HopperNoVel-v5", env, tmp_path_factory.mktemp("hopper"))


def _runner(case: dict[str, Any], backend: str, n_envs: int) -> PolicyRunner:
    return PolicyRunner(case["onnx"] if backend == "onnx" else load_program(case["program"]), n_envs=n_envs)


def _compare_rollout(case: dict[str, Any], runner: PolicyRunner, env: VecEnv, n_steps: int = N_STEPS) -> np.ndarray:
    """
    Step ``env`` with ``model.predict`` and check the runner's actions and windows against it at every step.

    :return: which envs started an episode at each step after the first, shape (n_steps - 1, n_envs)
    """
    model, vec_normalize = case["model"], case["vec_normalize"]
    env.seed(3)
    obs = env.reset()
    state, episode_start = None, np.ones(env.num_envs, dtype=bool)
    restarts = []
    for step in range(n_steps):
        policy_obs = obs if vec_normalize is None else vec_normalize.normalize_obs(obs)
        action, state = model.predict(policy_obs, state=state, episode_start=episode_start, deterministic=True)
        runner_action = runner.step(obs, episode_start=episode_start)
        assert runner_action.shape == action.shape
        np.testing.assert_allclose(runner_action, action, rtol=0, atol=ATOL, err_msg=f"step {step}")
        windows = runner.windows
        for name, ours, theirs in zip(("observations", "actions", "mask"), windows, state, strict=True):
            np.testing.assert_allclose(ours, theirs, rtol=0, atol=ATOL, err_msg=f"{name} at step {step}")
        obs, _, dones, _ = env.step(action)
        if step < n_steps - 1:
            restarts.append(dones)
        episode_start = dones
    return np.array(restarts, dtype=bool)


@pytest.mark.parametrize("backend", ["onnx", "program"])
@pytest.mark.parametrize("case_name", ["pendulum", "hopper"])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_exported_actions_match_predict(case_name: str, backend: str, n_envs: int, request: pytest.FixtureRequest) -> None:
    case = request.getfixturevalue(case_name)
    env = _vec_env(case["env_id"], n_envs)
    restarts = _compare_rollout(case, _runner(case, backend, n_envs), env)
    # Every env starts a new episode within the rollout, and (2 envs on Pendulum, which only truncates) one does while
    # the other goes on; an untrained hopper may fall at the same step in both envs
    assert restarts.any(axis=0).all()
    if n_envs == 2 and case_name == "pendulum":
        assert (restarts.any(axis=1) & ~restarts.all(axis=1)).any()


@pytest.mark.parametrize("algo", OTHER_ALGOS)
def test_other_algorithms(algo: type[BaseAlgorithm], tmp_path: Path) -> None:
    # Every algorithm of the package that shares the multi-view policy exports, its deterministic action included
    model = algo("MlpMultiViewPolicy", "PendulumNoVel-v1", learning_starts=50, buffer_size=1000, policy_kwargs=TINY_POLICY)
    model.learn(100)
    case = _exported(model, "PendulumNoVel-v1", None, tmp_path)
    for backend in ("onnx", "program"):
        assert _compare_rollout(case, _runner(case, backend, 2), _vec_env("PendulumNoVel-v1", 2)).any(axis=0).all()


@pytest.mark.parametrize(
    "policy_kwargs",
    [
        dict(history_length=3, share_features_extractor=False, history_symlog=True),
        dict(history_length=11, history_chunk_size=4, future_action=True, normalize_future=True),
        dict(history_length=5, views=("history", "future"), future_features=False),
    ],
)
def test_policy_settings(policy_kwargs: dict[str, Any]) -> None:
    # The settings that change what acting computes; the window is of several lengths against the chunk size
    kwargs = dict(policy_kwargs)
    history_length = kwargs.pop("history_length")
    model = MVRL(
        "MlpMultiViewPolicy",
        "PendulumNoVel-v1",
        history_length=history_length,
        learning_starts=20,
        buffer_size=200,
        policy_kwargs=dict(**TINY_POLICY, **kwargs),
        seed=1,
    )
    model.learn(40)
    case = dict(model=model, env_id="PendulumNoVel-v1", vec_normalize=None)
    restarts = _compare_rollout(case, PolicyRunner(load_program_from(model), n_envs=2), _vec_env("PendulumNoVel-v1", 2))
    assert restarts.any(axis=0).all()


def test_single_env_without_batch_dimension(pendulum: dict[str, Any]) -> None:
    # As predict, a runner of one env takes and returns one observation and one action without the n_envs dimension
    model, runner = pendulum["model"], PolicyRunner(pendulum["onnx"])
    env = gym.make("PendulumNoVel-v1")
    obs, _ = env.reset(seed=1)
    state = None
    for step in range(30):
        action, state = model.predict(obs, state=state, episode_start=np.array([step == 0]), deterministic=True)
        runner_action = runner.step(obs, episode_start=np.array([step == 0]))
        assert runner_action.shape == action.shape == (1,)
        np.testing.assert_allclose(runner_action, action, rtol=0, atol=ATOL)
        obs, *_ = env.step(action)
    # reset() clears every window, as predict(state=None)
    runner.reset()
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(runner.step(obs), action, rtol=0, atol=ATOL)


def test_outputs_and_metadata(hopper: dict[str, Any]) -> None:
    model, vec_normalize = hopper["model"], hopper["vec_normalize"]
    actor = OnnxActor(hopper["onnx"])
    assert (actor.history_length, actor.observation_shape, actor.action_dim) == (15, (5,), 3)
    metadata = actor.metadata
    assert metadata["inputs"] == list(INPUT_NAMES) and metadata["outputs"] == list(OUTPUT_NAMES)
    np.testing.assert_array_equal(metadata["action_low"], model.action_space.low)
    np.testing.assert_allclose(metadata["normalization"]["mean"], vec_normalize.obs_rms.mean)
    assert metadata["normalization"]["clip_obs"] == vec_normalize.clip_obs
    assert load_program(hopper["program"]).metadata == metadata
    # The graph normalizes the current observation, and says so: window_observation is what VecNormalize gives
    raw = np.random.default_rng(0).normal(size=(4, 5)) * 3
    windows = [np.zeros((4, 15, 5), np.float32), np.zeros((4, 15, 3), np.float32), np.zeros((4, 15), np.float32)]
    action, scaled_action, window_observation = actor(raw.astype(np.float32), *windows)
    np.testing.assert_allclose(window_observation, vec_normalize.normalize_obs(raw), rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(scaled_action) <= 1)
    np.testing.assert_allclose(action, model.policy.unscale_action(scaled_action), rtol=1e-6, atol=1e-6)
    # No critic or target weights in the files: acting reads the actor and its encoder only
    names = [tensor.name for tensor in onnx.load(hopper["onnx"]).graph.initializer]
    assert any("actor.mu" in name for name in names)
    for exported in (names, list(load_program(hopper["program"]).program.state_dict)):
        assert not [name for name in exported if "q_networks" in name or "_target" in name], exported


def test_vec_normalize_options(hopper: dict[str, Any], tmp_path: Path) -> None:
    model, vec_normalize = hopper["model"], hopper["vec_normalize"]
    vec_normalize.save(tmp_path / "vecnormalize.pkl")
    from_file = ObservationNormalization.from_vec_normalize(tmp_path / "vecnormalize.pkl")
    from_env = ObservationNormalization.from_vec_normalize(vec_normalize)
    assert from_file is not None and from_env is not None
    np.testing.assert_array_equal(from_file.mean, vec_normalize.obs_rms.mean)
    np.testing.assert_array_equal(from_file.var, from_env.var)
    assert (from_file.epsilon, from_file.clip_obs) == (vec_normalize.epsilon, vec_normalize.clip_obs)
    # The model's own VecNormalize by default, none with False, a saved one by path
    assert make_exportable(model).normalization is not None
    assert make_exportable(model, vec_normalize=False).normalization is None
    model.save(tmp_path / "model")
    loaded = MVRL.load(tmp_path / "model", buffer_size=1)
    assert make_exportable(loaded).normalization is None
    restored = make_exportable(loaded, vec_normalize=tmp_path / "vecnormalize.pkl")
    np.testing.assert_allclose(restored.obs_mean.numpy(), vec_normalize.obs_rms.mean.astype(np.float32))
    with pytest.raises(ValueError, match=r"no VecNormalize env: pass the VecNormalize or the path"):
        make_exportable(loaded, vec_normalize=True)
    no_obs = VecNormalize(_vec_env("HopperNoVel-v5", 1), norm_obs=False)
    assert ObservationNormalization.from_vec_normalize(no_obs) is None
    other = VecNormalize(_vec_env("PendulumNoVel-v1", 1))
    with pytest.raises(ValueError, match=r"observations of shape \(3,\), the policy takes \(5,\)"):
        make_exportable(model, vec_normalize=other)


def test_policy_is_left_as_it_was(pendulum: dict[str, Any]) -> None:
    policy = pendulum["model"].policy
    before = {name: value.clone() for name, value in policy.state_dict().items()}
    actor = make_exportable(policy)
    # The export works on a CPU copy without the critics: the policy keeps its own modules and weights
    assert actor.policy is not policy and policy.critic_target is not None and policy.critic.q_networks is not None
    assert actor.policy.critic_target is None and actor.policy.actor_target is None
    after = policy.state_dict()
    assert before.keys() == after.keys() and all(th.equal(before[name], after[name]) for name in before)


def test_views_without_history() -> None:
    # The window inputs stay inputs even when no view reads them, so the runner works the same
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(**TINY_POLICY, views=("present",)))
    actor = load_program_from(model)
    runner = PolicyRunner(actor, n_envs=2)
    obs = np.random.default_rng(0).normal(size=(2, 3)).astype(np.float32)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(runner.step(obs), action, rtol=0, atol=ATOL)


def load_program_from(model: MVRL) -> Callable[..., Any]:
    """The torch.export program of a model, saved and loaded back."""
    path = Path("policy.pt2")
    export_program(model, path)
    return load_program(path)


def test_runner_errors(pendulum: dict[str, Any]) -> None:
    runner = PolicyRunner(pendulum["onnx"], n_envs=2)
    obs = np.zeros((2, 3), dtype=np.float32)
    with pytest.raises(ValueError, match=r"observation must have shape \(n_envs, \*obs_shape\) = \(2, 3\), got \(3, 3\): "):
        runner.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"got \(3, 3\): create the runner with n_envs=3"):
        runner.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"got \(2, 4\): pass the observation the policy was trained on"):
        runner.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"\(or \(3,\) for a single env\), got \(2,\)"):
        PolicyRunner(pendulum["onnx"]).step(np.zeros(2))
    with pytest.raises(ValueError, match=r"episode_start must have one entry per env, shape \(2,\), got shape \(3,\): pass"):
        runner.step(obs, episode_start=np.array([True, False, True]))
    with pytest.raises(ValueError, match=r"or create the runner with n_envs=1"):
        runner.step(obs, episode_start=True)
    # A failed step leaves the windows as they were
    assert not runner.windows.mask.any()
    with pytest.raises(ValueError, match=r"n_envs must be a positive int, got 0"):
        PolicyRunner(pendulum["onnx"], n_envs=0)
    with pytest.raises(TypeError, match=r"without \['history_length', 'observation_shape', 'action_dim'\]"):
        PolicyRunner(lambda *inputs: inputs)


def test_export_rejects_other_policies() -> None:
    td3 = TD3("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(TypeError, match=r"a multi-view policy \(MVRL's\), got TD3Policy, which has no actor_features"):
        export_program(td3)


WITHOUT_TORCH = textwrap.dedent(
    """
    import importlib.util, json, sys
    import numpy as np

    # No torch, no sb3_mvrl: only numpy, onnxruntime and the runner file copied next to the graph
    sys.modules["torch"] = None
    sys.modules["sb3_mvrl"] = None
    spec = importlib.util.spec_from_file_location("mvrl_runner", sys.argv[1])
    runner_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(runner_module)
    data = np.load(sys.argv[3])
    runner = runner_module.PolicyRunner(sys.argv[2], n_envs=2)
    actions = [runner.step(obs, episode_start=start) for obs, start in zip(data["observations"], data["starts"])]
    assert "torch" not in sys.modules or sys.modules["torch"] is None
    np.save(sys.argv[4], np.array(actions))
    """
)


def test_runner_without_torch(pendulum: dict[str, Any], tmp_path: Path) -> None:
    runner_file = copy_runner(tmp_path / "deploy")
    assert runner_file.name == "mvrl_runner.py"
    # At the top of the file the standard library and numpy only; onnxruntime is imported where a graph is loaded
    tree = ast.parse(runner_file.read_text())
    top = {alias.name.split(".")[0] for node in tree.body if isinstance(node, ast.Import) for alias in node.names}
    top |= {node.module.split(".")[0] for node in tree.body if isinstance(node, ast.ImportFrom) and node.module}
    assert top == {"json", "os", "collections", "typing", "numpy"}
    rng = np.random.default_rng(0)
    observations = rng.normal(size=(12, 2, 3)).astype(np.float32)
    starts = np.zeros((12, 2), dtype=bool)
    starts[0] = True
    starts[5, 1] = True
    np.savez(tmp_path / "inputs.npz", observations=observations, starts=starts)
    command = [sys.executable, "-c", WITHOUT_TORCH, str(runner_file), str(pendulum["onnx"]), str(tmp_path / "inputs.npz")]
    result = subprocess.run([*command, str(tmp_path / "actions.npy")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    state, expected = None, []
    for obs, start in zip(observations, starts, strict=True):
        action, state = pendulum["model"].predict(obs, state=state, episode_start=start, deterministic=True)
        expected.append(action)
    np.testing.assert_allclose(np.load(tmp_path / "actions.npy"), np.array(expected), rtol=0, atol=ATOL)


def test_onnx_metadata_is_json(pendulum: dict[str, Any]) -> None:
    props = {prop.key: prop.value for prop in onnx.load(pendulum["onnx"]).metadata_props}
    metadata = json.loads(props["sb3_mvrl"])
    assert metadata["history_length"] == 7 and metadata["normalization"] is None
    assert metadata["observation_shape"] == [3] and metadata["action_shape"] == [1]


def test_docs_page_example(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    page = (ROOT / "docs" / "export.md").read_text(encoding="utf-8")
    index = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    assert "\nexport\n" in index, "docs/export.md is in a toctree of docs/index.md"
    blocks = python_blocks(page)
    assert len(blocks) >= 4, "training and export, the runner on one env, on two, torch.export"
    code, n_subs = LEARN_CALL.subn("model.learn(300", "\n".join(blocks))
    assert n_subs == 1
    assert "export_onnx(" in code and "export_program(" in code and "PolicyRunner(" in code and "copy_runner(" in code
    # The page's code adds deploy/ to sys.path and imports the runner copied there: both are undone afterwards
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.delitem(sys.modules, "mvrl_runner", raising=False)
    namespace: dict[str, Any] = {"__name__": "__export_page__"}
    try:
        exec(compile(code, "docs/export.md", "exec"), namespace)
    finally:
        runner_module = sys.modules.pop("mvrl_runner", None)
    assert (
        runner_module is not None and Path(runner_module.__file__).resolve() == (tmp_path / "deploy/mvrl_runner.py").resolve()
    )
    assert (tmp_path / "deploy" / "mvrl_pendulum.onnx").is_file() and (tmp_path / "deploy" / "mvrl_pendulum.pt2").is_file()
    # The last loop compared every action with predict's on normalized observations, over 400 steps of 2 envs
    assert namespace["state"] is not None and namespace["runner"].n_envs == 2


def test_the_hopper_case_has_a_dividing_scale(hopper):
    # The rollout tests' precondition: the Hopper case's scale divides some dimension, so that the exported actions
    # they compare with predict's go through a scale that acts
    scale = hopper["model"].policy.history_scale
    assert scale.fixed and scale.bound == 0.5 and bool((scale.scale() > 1.0).any())


@pytest.mark.parametrize("backend", ["onnx", "program"])
def test_runner_and_predict_follow_one_rule_for_bad_input(pendulum: dict[str, Any], backend: str):
    model, runner = pendulum["model"], _runner(pendulum, backend, 2)
    obs = np.zeros((2, 3), dtype=np.float32)
    _, state = model.predict(obs, episode_start=np.ones(2, dtype=bool))
    runner.step(obs, episode_start=np.ones(2, dtype=bool))
    # The same errors, with hints that are valid (no n_envs=0 for an empty episode_start)
    for bad, match in (
        (np.array([0.3, 1.0]), "booleans .or numbers that are exactly 0 or 1"),
        (np.array(["False", "True"]), "booleans .or numbers that are exactly 0 or 1"),
        (np.array([], dtype=bool), r"one entry per env, shape \(2,\), got shape \(0,\)"),
    ):
        for act in (
            lambda bad=bad: model.predict(obs, state=state, episode_start=bad),
            lambda bad=bad: runner.step(obs, episode_start=bad),
        ):
            with pytest.raises(ValueError, match=match) as error:
                act()
            assert "n_envs=0" not in str(error.value)
    # A non-finite observation is an error at both, naming the env and the dimensions; the runner's windows are kept
    windows = runner.windows
    for value in (np.nan, np.inf, -np.inf):
        bad_obs = obs.copy()
        bad_obs[1, 2] = value
        for act in (lambda bad=bad_obs: model.predict(bad, state=state), lambda bad=bad_obs: runner.step(bad)):
            with pytest.raises(ValueError, match=r"non-finite observation .*env 1, dimensions \[2\]"):
                act()
    assert all(np.array_equal(a, b) for a, b in zip(runner.windows, windows, strict=True))


def test_the_runner_opt_out_lets_nan_in_and_a_start_clears_it(pendulum: dict[str, Any]):
    runner = PolicyRunner(load_program(pendulum["program"]), allow_non_finite=True)
    obs = np.array([0.1, 0.2, 0.0], dtype=np.float32)
    fresh = runner.step(obs, episode_start=np.array([True]))
    runner.step(np.array([np.nan, 0.2, 0.0], dtype=np.float32))
    assert np.isnan(runner.windows.observations).any()
    np.testing.assert_array_equal(runner.step(obs, episode_start=np.array([True])), fresh)
