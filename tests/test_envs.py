"""Tests of the partially observed task suite (sb3_mvrl.envs)."""

import math
import pickle
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import sb3_mvrl  # noqa: F401  (registers the ids)
from sb3_mvrl.envs import (
    POMDP_ENV_IDS,
    Flicker,
    GaussianNoise,
    RemovePosition,
    RemoveVelocity,
    SensorMissing,
    ZeroDimensions,
    base_env_id,
    make_pomdp,
    observation_layout,
    register_pomdp_envs,
)
from sb3_mvrl.envs.registration import ENTRY_POINT, MASK_VELOCITY_ENTRY_POINT
from sb3_mvrl.envs.wrappers import OBSERVATION_LAYOUTS, ObservationLayout

# Written out independently of the package's table: (observation size, positions, velocities)
LAYOUTS: dict[str, tuple[int, list[int], list[int]]] = {
    "HalfCheetah-v5": (17, list(range(0, 8)), list(range(8, 17))),
    "Hopper-v5": (11, list(range(0, 5)), list(range(5, 11))),
    "Walker2d-v5": (17, list(range(0, 8)), list(range(8, 17))),
    "Ant-v5": (105, list(range(0, 13)), list(range(13, 27))),
    "Pendulum-v1": (3, [0, 1], [2]),
}
MUJOCO_IDS = ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"]
VARIANTS = ["NoVel", "NoPos", "Flicker", "Noise", "Missing"]
EXPECTED_IDS = [f"{name}{variant}-v5" for name in ("HalfCheetah", "Hopper", "Walker2d", "Ant") for variant in VARIANTS] + [
    "PendulumNoPos-v1",
    "PendulumFlicker-v1",
    "PendulumNoise-v1",
    "PendulumMissing-v1",
]
# Every id of the suite: ours, and the RL Zoo's PendulumNoVel-v1 as sb3_mvrl registers it in rl_zoo3's absence
ALL_IDS = [*EXPECTED_IDS, "PendulumNoVel-v1"]
# Number of binomial / normal standard deviations allowed in the rate tests: a false failure has odds below 1e-6
N_STD = 5.0


@pytest.fixture(autouse=True)
def _run_in_tmp_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # MuJoCo appends its compiler warnings to MUJOCO_LOG.TXT in the working directory: keep that out of the checkout
    monkeypatch.chdir(tmp_path)


def _rollout(env: gym.Env, seed: int, n_steps: int) -> np.ndarray:
    """Observations of ``n_steps`` steps (reset observations included) with actions drawn from a fixed seed."""
    env.action_space.seed(seed + 1)
    obs, _ = env.reset(seed=seed)
    observations = [obs]
    for _ in range(n_steps - 1):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
        observations.append(obs)
    return np.array(observations)


def _paired(env: gym.Env, base_id: str, seed: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Rollouts of the wrapped env and of the plain base env with the same seed and actions."""
    return _rollout(env, seed, n_steps), _rollout(gym.make(base_id), seed, n_steps)


class _BoxEnv(gym.Env):
    """Minimal env with a given observation space, for spaces the registered tasks do not have."""

    def __init__(self, observation_space: spaces.Space) -> None:
        self.observation_space = observation_space
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        return self.observation_space.sample(), 0.0, False, False, {}


def test_registered_ids() -> None:
    assert sorted(POMDP_ENV_IDS) == sorted(EXPECTED_IDS)
    for env_id in EXPECTED_IDS:
        spec = gym.spec(env_id)
        assert spec.entry_point == ENTRY_POINT
        base_id = spec.kwargs["env_id"]
        assert env_id.replace(base_id.split("-v")[0], "", 1).split("-v")[0] in VARIANTS
        assert spec.max_episode_steps == gym.spec(base_id).max_episode_steps
    assert gym.spec("HalfCheetahNoVel-v5").kwargs == {
        "env_id": "HalfCheetah-v5",
        "kind": "novel",
        "indices": tuple(range(8, 17)),
    }
    assert gym.spec("AntNoPos-v5").kwargs["indices"] == tuple(range(0, 13))
    assert gym.spec("PendulumFlicker-v1").kwargs == {"env_id": "Pendulum-v1", "kind": "flicker", "p": 0.2}
    assert gym.spec("HopperNoise-v5").kwargs == {"env_id": "Hopper-v5", "kind": "noise", "sigma": 0.1}
    assert gym.spec("Walker2dMissing-v5").kwargs == {"env_id": "Walker2d-v5", "kind": "missing", "p": 0.1}
    assert gym.spec("PendulumNoPos-v1").max_episode_steps == 200
    assert gym.spec("AntFlicker-v5").max_episode_steps == 1000
    # rl-zoo3's id is never registered here
    assert "PendulumNoVel-v1" not in POMDP_ENV_IDS


def test_base_env_id_is_the_registered_original() -> None:
    # The id says it, and so does the registration: the env the variant wraps
    for env_id in POMDP_ENV_IDS:
        assert base_env_id(env_id) == gym.spec(env_id).kwargs["env_id"]
    assert base_env_id("PendulumNoVel-v1") == "Pendulum-v1"
    for env_id in ("HalfCheetah-v5", "NoVel-v1", "CartPole"):
        assert base_env_id(env_id) == env_id
    # PendulumNoVel-v1 is the package's own registration, not a corruption wrapper's
    assert "PendulumNoVel-v1" in gym.registry and gym.spec("PendulumNoVel-v1").entry_point != ENTRY_POINT
    # A second registration is a silent no-op
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert register_pomdp_envs() == []


@pytest.mark.parametrize("env_id", MUJOCO_IDS)
def test_layout_table_matches_observation_structure(env_id: str) -> None:
    env = gym.make(env_id)
    size, positions, velocities = LAYOUTS[env_id]
    assert env.observation_space.shape == (size,)
    layout = observation_layout(env)
    assert layout is not None
    assert (layout.size, list(layout.position), list(layout.velocity)) == (size, positions, velocities)


@pytest.mark.parametrize("env_id", ["Humanoid-v5", "HumanoidStandup-v5"])
def test_novel_drops_the_bodies_velocities_too(env_id: str) -> None:
    base = gym.make(env_id)
    structure = base.unwrapped.observation_structure
    blocks = {name: length for name, length in structure.items() if name != "skipped_qpos"}
    starts = dict(zip(blocks, np.cumsum([0, *blocks.values()])[:-1].tolist(), strict=True))
    velocity = [
        *range(starts["qvel"], starts["qvel"] + blocks["qvel"]),
        *range(starts["cvel"], starts["cvel"] + blocks["cvel"]),
    ]
    env = make_pomdp(env_id, "novel")
    assert env.observation_space.shape == (base.observation_space.shape[0] - blocks["qvel"] - blocks["cvel"],)
    assert sorted(env.get_wrapper_attr("indices")) == velocity
    observation, _ = env.reset(seed=0)
    full, _ = base.reset(seed=0)
    np.testing.assert_array_equal(observation, np.delete(full, velocity))


@pytest.mark.parametrize("base_id", list(LAYOUTS))
@pytest.mark.parametrize("variant", ["NoVel", "NoPos"])
def test_removed_dimensions_match_base(base_id: str, variant: str) -> None:
    size, positions, velocities = LAYOUTS[base_id]
    removed = velocities if variant == "NoVel" else positions
    kept = [i for i in range(size) if i not in removed]
    if base_id == "Pendulum-v1" and variant == "NoVel":
        env = make_pomdp(base_id, "novel")  # the registered id belongs to rl-zoo3
    else:
        env = gym.make(base_id.replace("-v", f"{variant}-v"))
    base_space = gym.make(base_id).observation_space
    assert env.observation_space.shape == (len(kept),)
    assert env.observation_space.dtype == base_space.dtype
    np.testing.assert_array_equal(env.observation_space.low, base_space.low[kept])
    np.testing.assert_array_equal(env.observation_space.high, base_space.high[kept])

    # Hopper and Walker2d fall within a few dozen random steps, so this also crosses episode boundaries
    observations, base_observations = _paired(env, base_id, seed=3, n_steps=300)
    assert observations.dtype == base_space.dtype
    np.testing.assert_array_equal(observations, base_observations[:, kept])


def test_ant_keeps_contact_forces() -> None:
    for variant, removed in (("NoVel", range(13, 27)), ("NoPos", range(0, 13))):
        env = gym.make(f"Ant{variant}-v5")
        assert env.unwrapped.spec is not None
        assert env.get_wrapper_attr("kept_indices")[-78:] == tuple(range(27, 105))
        assert env.get_wrapper_attr("indices") == tuple(removed)


def test_layout_follows_non_default_options() -> None:
    # With the x position included, HalfCheetah has 18 dims: positions 0-8, velocities 9-17
    env = make_pomdp("HalfCheetah-v5", "novel", exclude_current_positions_from_observation=False)
    assert env.observation_space.shape == (9,)
    assert env.get_wrapper_attr("indices") == tuple(range(9, 18))
    env = make_pomdp("Ant-v5", "nopos", include_cfrc_ext_in_observation=False)
    assert env.observation_space.shape == (14,)
    # The registered indices only hold for the default options
    with pytest.raises(ValueError, match=r"change the observation layout.*pass indices="):
        gym.make("HalfCheetahNoVel-v5", exclude_current_positions_from_observation=False)


def test_explicit_indices() -> None:
    env = gym.make("HalfCheetahNoVel-v5", indices=[16, 0])
    assert env.spec is not None and env.spec.kwargs["indices"] == [16, 0]
    assert env.observation_space.shape == (15,)
    observations, base_observations = _paired(env, "HalfCheetah-v5", seed=0, n_steps=20)
    np.testing.assert_array_equal(observations, base_observations[:, 1:16])

    env = make_pomdp("MountainCarContinuous-v0", "novel", indices=np.array([1]))
    assert env.observation_space.shape == (1,)
    observations, base_observations = _paired(env, "MountainCarContinuous-v0", seed=0, n_steps=20)
    np.testing.assert_array_equal(observations, base_observations[:, :1])


@pytest.mark.parametrize("env_id", ["PendulumFlicker-v1", "HalfCheetahFlicker-v5"])
def test_flicker_rate(env_id: str) -> None:
    n_steps, p = 3000, 0.2
    env = gym.make(env_id)
    observations, base_observations = _paired(env, gym.spec(env_id).kwargs["env_id"], seed=0, n_steps=n_steps)
    assert observations.dtype == base_observations.dtype
    assert not np.any(np.all(base_observations == 0, axis=1))
    blank = np.all(observations == 0, axis=1)
    # Between blanks the observation is untouched, and the base trajectory is not disturbed by the draws
    np.testing.assert_array_equal(observations[~blank], base_observations[~blank])
    assert abs(blank.mean() - p) < N_STD * math.sqrt(p * (1 - p) / n_steps)


@pytest.mark.parametrize(
    ("env_id", "n_steps"), [("PendulumMissing-v1", 3000), ("HalfCheetahMissing-v5", 3000), ("AntMissing-v5", 500)]
)
def test_missing_rate(env_id: str, n_steps: int) -> None:
    p = 0.1
    env = gym.make(env_id)
    observations, base_observations = _paired(env, gym.spec(env_id).kwargs["env_id"], seed=0, n_steps=n_steps)
    assert observations.dtype == base_observations.dtype
    # Every entry is either untouched or zero (Ant's contact forces are often zero already, so only count non-zero ones)
    untouched = observations == base_observations
    assert np.all(untouched | (observations == 0))
    observable = base_observations != 0
    missing = ~untouched & observable
    n = observable.sum()
    assert abs(missing.sum() / n - p) < N_STD * math.sqrt(p * (1 - p) / n)
    # Dimensions go missing independently, not whole observations at once
    per_step = missing.sum(axis=1)
    assert np.any((per_step > 0) & (per_step < observable.sum(axis=1)))


@pytest.mark.parametrize("env_id", ["PendulumNoise-v1", "HalfCheetahNoise-v5"])
def test_noise_scale(env_id: str) -> None:
    n_steps, sigma = 3000, 0.1
    env = gym.make(env_id)
    observations, base_observations = _paired(env, gym.spec(env_id).kwargs["env_id"], seed=0, n_steps=n_steps)
    assert observations.dtype == base_observations.dtype
    residuals = observations.astype(np.float64) - base_observations
    n = residuals.size
    assert abs(residuals.mean()) < N_STD * sigma / math.sqrt(n)
    assert abs(residuals.std() - sigma) < N_STD * sigma / math.sqrt(2 * n)
    # Every dimension is noisy, with the same scale
    per_dim_std = residuals.std(axis=0)
    assert np.all(np.abs(per_dim_std - sigma) < N_STD * sigma / math.sqrt(2 * n_steps))


@pytest.mark.parametrize("variant", ["Flicker", "Noise", "Missing"])
@pytest.mark.parametrize("name", ["Pendulum{}-v1", "HalfCheetah{}-v5"])
def test_corruption_is_reproducible(name: str, variant: str) -> None:
    env_id = name.format(variant)
    base_id = gym.spec(env_id).kwargs["env_id"]
    first = _rollout(gym.make(env_id), seed=7, n_steps=400)
    np.testing.assert_array_equal(_rollout(gym.make(env_id), seed=7, n_steps=400), first)
    # Re-seeding the same instance restarts the same corrupted episode
    env = gym.make(env_id)
    _rollout(env, seed=8, n_steps=50)
    np.testing.assert_array_equal(_rollout(env, seed=7, n_steps=400), first)

    # Another seed gives another corruption pattern (compared relative to the base env of that seed)
    def pattern(seed: int) -> np.ndarray:
        observations, base_observations = _paired(gym.make(env_id), base_id, seed=seed, n_steps=400)
        return observations != base_observations if variant != "Noise" else observations - base_observations

    # Computed twice on fresh envs, the same seed's pattern is the same: the difference below is the seed's
    np.testing.assert_array_equal(pattern(7), pattern(7))
    assert not np.array_equal(pattern(7), pattern(9))


def test_reset_observation_is_corrupted() -> None:
    base_obs, _ = gym.make("Pendulum-v1").reset(seed=0)
    obs, _ = make_pomdp("Pendulum-v1", "flicker", p=1.0).reset(seed=0)
    np.testing.assert_array_equal(obs, np.zeros(3, dtype=np.float32))
    obs, _ = make_pomdp("Pendulum-v1", "missing", p=1.0).reset(seed=0)
    np.testing.assert_array_equal(obs, np.zeros(3, dtype=np.float32))
    obs, _ = make_pomdp("Pendulum-v1", "noise", sigma=0.5).reset(seed=0)
    assert np.all(obs != base_obs)
    # p = 0 and sigma = 0 leave the observation untouched
    for kind, kwargs in (("flicker", {"p": 0.0}), ("missing", {"p": 0.0}), ("noise", {"sigma": 0.0})):
        observations, base_observations = _paired(make_pomdp("Pendulum-v1", kind, **kwargs), "Pendulum-v1", seed=0, n_steps=50)
        np.testing.assert_array_equal(observations, base_observations)


def test_spaces_stay_consistent() -> None:
    env = gym.make("PendulumNoise-v1")
    assert env.observation_space == spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
    # Zeroing keeps Pendulum's bounds, which already contain 0
    assert gym.make("PendulumMissing-v1").observation_space == gym.make("Pendulum-v1").observation_space
    # Bounds that exclude 0 are widened so that a zeroed observation stays inside the space
    positive = _BoxEnv(spaces.Box(1.0, 2.0, shape=(4,), dtype=np.float32))
    for wrapper in (Flicker(positive, p=1.0), SensorMissing(positive, p=1.0)):
        obs, _ = wrapper.reset(seed=0)
        assert obs.dtype == np.float32 and obs in wrapper.observation_space
        np.testing.assert_array_equal(wrapper.observation_space.low, np.zeros(4))
        np.testing.assert_array_equal(wrapper.observation_space.high, np.full(4, 2.0))
    # Integer observations keep their dtype when dimensions are dropped or zeroed
    integer = _BoxEnv(spaces.Box(0, 10, shape=(3,), dtype=np.int64))
    for wrapper in (RemoveVelocity(integer, indices=[2]), SensorMissing(integer, p=0.5)):
        obs, _ = wrapper.reset(seed=0)
        assert obs.dtype == np.int64 and obs in wrapper.observation_space


def test_repr_says_what_is_done() -> None:
    assert str(gym.make("HalfCheetahFlicker-v5")).startswith(
        "<TimeLimit<OrderEnforcing<PassiveEnvChecker<Flicker(p=0.2)<HalfCheetahEnv"
    )
    assert repr(make_pomdp("Pendulum-v1", "noise", sigma=0.3)).startswith("<GaussianNoise(sigma=0.3)<TimeLimit<")
    assert repr(make_pomdp("Pendulum-v1", "missing", p=0.25)).startswith("<SensorMissing(p=0.25)<TimeLimit<")
    assert repr(make_pomdp("Pendulum-v1", "novel")).startswith("<RemoveVelocity(indices=(2,))<TimeLimit<")
    assert "<RemovePosition(indices=(0, 1, 2, 3, 4))<HopperEnv" in repr(gym.make("HopperNoPos-v5"))


class FrameEnv(gym.Env):
    """Renders its step count, so that a list of frames shows which steps it holds."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    observation_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.full(2, 0.5, dtype=np.float32), 0.0, False, False, {}

    def render(self) -> np.ndarray:
        return np.full((2, 2, 3), self.t, dtype=np.uint8)


def test_list_render_modes_collect_frames_as_for_the_base_id(monkeypatch: pytest.MonkeyPatch) -> None:
    gym.register("FrameBase-v0", entry_point=FrameEnv, max_episode_steps=10)
    # The RL Zoo's NoVel ids, where rl_zoo3 has not registered them, take the same path
    monkeypatch.setitem(OBSERVATION_LAYOUTS, "FrameBase-v0", ObservationLayout(2, (0,), (1,)))
    gym.register("FrameNoVel-v0", entry_point=MASK_VELOCITY_ENTRY_POINT, kwargs={"env_id": "FrameBase-v0"})
    gym.register("FrameFlicker-v0", entry_point=ENTRY_POINT, kwargs={"env_id": "FrameBase-v0", "kind": "flicker", "p": 0.5})
    try:
        for env_id in ("FrameBase-v0", "FrameFlicker-v0", "FrameNoVel-v0"):
            env = gym.make(env_id, render_mode="rgb_array_list")
            env.reset(seed=0)
            env.step(env.action_space.sample())
            env.step(env.action_space.sample())
            frames = env.render()
            assert env.render_mode == "rgb_array_list", env_id
            assert [int(frame[0, 0, 0]) for frame in frames] == [0, 1, 2], env_id
            assert gym.make(env.spec).render_mode == "rgb_array_list"
            # The single-frame mode stays as it was
            env = gym.make(env_id, render_mode="rgb_array")
            env.reset(seed=0)
            assert env.render_mode == "rgb_array" and env.render().shape == (2, 2, 3)
    finally:
        del gym.registry["FrameBase-v0"], gym.registry["FrameFlicker-v0"], gym.registry["FrameNoVel-v0"]


def test_options_are_forwarded() -> None:
    env = gym.make("PendulumFlicker-v1", render_mode="rgb_array", p=0.5, g=5.0)
    assert env.unwrapped.render_mode == "rgb_array"
    assert env.unwrapped.g == 5.0
    assert env.get_wrapper_attr("p") == 0.5
    assert env.spec is not None and env.spec.kwargs["p"] == 0.5
    env = make_pomdp("HalfCheetah-v5", "noise", sigma=0.2, ctrl_cost_weight=0.5)
    assert env.unwrapped._ctrl_cost_weight == 0.5
    # The wrapper is recorded in the spec, so the env can be rebuilt from it
    env = make_pomdp("Pendulum-v1", "missing", p=0.3)
    assert str(gym.make(env.spec)) == str(env)


def _check_env_strict(env: gym.Env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Only the checker's advice is silenced: it always flags a wrapped env, Pendulum's [-2, 2] action space, and
        # infinite bounds, which MuJoCo tasks already have and GaussianNoise needs
        warnings.filterwarnings("ignore", message=r".*is different from the unwrapped version")
        warnings.filterwarnings("ignore", message=r".*we recommend using a symmetric and normalized space")
        warnings.filterwarnings("ignore", message=r".*Box observation space (minimum|maximum) value is -?infinity")
        # Rendering would need pygame / OpenGL, which have nothing to do with the wrappers
        check_env(env, skip_render_check=True)


@pytest.fixture
def registered_here(monkeypatch: pytest.MonkeyPatch) -> None:
    # rl_zoo3 (imported by another test) replaces the PendulumNoVel-v1 registered here: test ours, then restore
    if gym.spec("PendulumNoVel-v1").entry_point != MASK_VELOCITY_ENTRY_POINT:
        monkeypatch.delitem(gym.registry, "PendulumNoVel-v1")
        assert register_pomdp_envs() == ["PendulumNoVel-v1"]


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env(env_id: str, registered_here: None) -> None:
    env = gym.make(env_id)
    _check_env_strict(env)
    # The spec rebuilds the same env: the same wrappers, and the same observations for the same seed and actions
    assert env.spec is not None
    assert pickle.loads(pickle.dumps(env.spec)) == env.spec
    remade = gym.make(env.spec)
    assert remade.spec == env.spec and str(remade) == str(env)
    np.testing.assert_array_equal(_rollout(remade, seed=5, n_steps=40), _rollout(env, seed=5, n_steps=40))
    if env_id == "PendulumNoVel-v1":
        assert gym.spec(env_id).entry_point == MASK_VELOCITY_ENTRY_POINT
        assert env.spec.max_episode_steps == 200


def test_zero_dimensions() -> None:
    base = gym.make("Pendulum-v1")
    env = ZeroDimensions(gym.make("Pendulum-v1"), [2, 0])
    assert env.indices == (0, 2) and str(env).startswith("<ZeroDimensions(indices=(0, 2))<")
    assert env.observation_space == base.observation_space
    obs, base_obs = env.reset(seed=1)[0], base.reset(seed=1)[0]
    assert obs.dtype == base_obs.dtype
    np.testing.assert_array_equal(obs, [0.0, base_obs[1], 0.0])
    # A bound that excludes 0 is widened to include it, on the zeroed dimensions only
    shifted = ZeroDimensions(_BoxEnv(spaces.Box(1.0, 2.0, shape=(3,), dtype=np.float32)), [1])
    np.testing.assert_array_equal(shifted.observation_space.low, [1.0, 0.0, 1.0])
    np.testing.assert_array_equal(shifted.observation_space.high, [2.0, 2.0, 2.0])
    for bad, error, match in (
        ([], ValueError, "indices is empty, so the wrapper would zero nothing"),
        ([3], ValueError, "index 3 is out of range for an observation of 3 dimensions"),
        ([1, 1], ValueError, "duplicates"),
        ("2", TypeError, "sequence of ints"),
    ):
        with pytest.raises(error, match=match):
            ZeroDimensions(gym.make("Pendulum-v1"), bad)


@pytest.mark.parametrize("kind", ["novel", "nopos", "flicker", "noise", "missing"])
def test_check_env_make_pomdp(kind: str) -> None:
    _check_env_strict(make_pomdp("Pendulum-v1", kind))


def test_bad_input() -> None:
    discrete = gym.make("FrozenLake-v1")
    for kind in ("novel", "nopos", "flicker", "noise", "missing"):
        with pytest.raises(TypeError, match=r"needs a Box observation space.*FlattenObservation"):
            make_pomdp(discrete, kind, **({"indices": [0]} if kind in ("novel", "nopos") else {}))
    image = _BoxEnv(spaces.Box(0.0, 1.0, shape=(2, 2), dtype=np.float32))
    for wrapper in (Flicker, GaussianNoise, SensorMissing):
        with pytest.raises(ValueError, match=r"1-D Box.*FlattenObservation"):
            wrapper(image)
    with pytest.raises(ValueError, match=r"1-D Box"):
        RemoveVelocity(image, indices=[0])

    with pytest.raises(
        ValueError, match=r"Unknown kind 'blur', valid kinds are: 'novel', 'nopos', 'flicker', 'noise', 'missing'"
    ):
        make_pomdp("Pendulum-v1", "blur")
    with pytest.raises(ValueError, match=r"valid kinds are"):
        make_pomdp("Pendulum-v1", None)  # type: ignore[arg-type]

    for kind in ("flicker", "missing"):
        for p in (-0.1, 1.5, float("nan")):
            with pytest.raises(ValueError, match=r"p must be a probability in \[0, 1\]"):
                make_pomdp("Pendulum-v1", kind, p=p)
        with pytest.raises(TypeError, match=r"p must be a number"):
            make_pomdp("Pendulum-v1", kind, p="0.1")
    with pytest.raises(ValueError, match=r"p must be a probability"):
        gym.make("HalfCheetahFlicker-v5", p=2.0)
    for sigma in (-0.1, float("inf")):
        with pytest.raises(ValueError, match=r"sigma must be a finite number >= 0"):
            make_pomdp("Pendulum-v1", "noise", sigma=sigma)
    with pytest.raises(TypeError, match=r"floating-point"):
        GaussianNoise(_BoxEnv(spaces.Box(0, 10, shape=(3,), dtype=np.int64)))

    # No known layout: the message says how to fix it
    for kind, wrapper in (("novel", "RemoveVelocity"), ("nopos", "RemovePosition")):
        with pytest.raises(ValueError, match=rf"{wrapper}: the .* dimensions of MountainCarContinuous-v0 .*pass indices="):
            make_pomdp("MountainCarContinuous-v0", kind)
    # Nor once a lower wrapper has changed the observation
    with pytest.raises(ValueError, match=r"pass indices="):
        RemoveVelocity(RemovePosition(gym.make("HalfCheetah-v5")))

    cheetah = gym.make("HalfCheetah-v5")
    with pytest.raises(ValueError, match=r"index 17 is out of range for an observation of 17 dimensions"):
        RemovePosition(cheetah, indices=[0, 17])
    with pytest.raises(ValueError, match=r"index -1 is out of range"):
        RemovePosition(cheetah, indices=[-1])
    with pytest.raises(ValueError, match=r"duplicates"):
        RemovePosition(cheetah, indices=[1, 1])
    with pytest.raises(ValueError, match=r"would remove all 17 dimensions"):
        RemoveVelocity(cheetah, indices=range(17))
    for empty in ([], (), np.array([], dtype=int)):
        with pytest.raises(ValueError, match=r"indices is empty, so the wrapper would remove nothing"):
            RemovePosition(cheetah, indices=empty)
    with pytest.raises(ValueError, match=r"would remove nothing"):
        gym.make("HopperNoVel-v5", indices=[])
    with pytest.raises(TypeError, match=r"indices must be ints"):
        RemoveVelocity(cheetah, indices=[1.0])
    with pytest.raises(TypeError, match=r"indices must be a sequence of ints"):
        RemoveVelocity(cheetah, indices=3)  # type: ignore[arg-type]

    with pytest.raises(TypeError, match=r"kind='noise' does not take p; its parameter is 'sigma'"):
        make_pomdp("Pendulum-v1", "noise", p=0.1)
    with pytest.raises(TypeError, match=r"kind='novel' does not take sigma"):
        gym.make("HopperNoVel-v5", sigma=0.1)
    with pytest.raises(TypeError, match=r"already built env.*pass a gymnasium id"):
        make_pomdp(gym.make("Pendulum-v1"), "flicker", g=5.0)
    with pytest.raises(TypeError, match=r"env_id must be a gymnasium id"):
        make_pomdp(3, "flicker")  # type: ignore[arg-type]


ORDER_SCRIPT = textwrap.dedent(
    """
    import importlib, sys, warnings
    import gymnasium as gym

    assert "HalfCheetahNoVel-v5" not in gym.registry
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if sys.argv[1] == "zoo_first":
            import rl_zoo3.import_envs
            import sb3_mvrl
        elif sys.argv[1] == "sb3_mvrl_zoo":
            import sb3_mvrl
            import sb3_mvrl.zoo
        else:
            import sb3_mvrl
            import rl_zoo3.import_envs
        importlib.reload(sb3_mvrl.envs)
        assert sb3_mvrl.envs.register_pomdp_envs() == []
    bad = [w for w in caught if "sb3_mvrl" in w.filename or "registration" in w.filename or "Overriding" in str(w.message)]
    # Imported after sb3_mvrl, rl_zoo3 replaces the PendulumNoVel-v1 registered in its absence (gymnasium warns);
    # sb3_mvrl.zoo removes it before importing rl_zoo3
    overriding = ["Overriding environment PendulumNoVel-v1"] if sys.argv[1] == "sb3_mvrl_first" else []
    assert [m for m in overriding if any(m in str(w.message) for w in bad)] == overriding
    assert len(bad) == len(overriding), [str(w.message) for w in bad]
    spec = gym.spec("PendulumNoVel-v1")
    assert spec.entry_point.__module__ == "rl_zoo3.import_envs", spec.entry_point
    # rl-zoo3's variant zeroes the velocity instead of dropping it
    env = gym.make("PendulumNoVel-v1")
    assert env.observation_space.shape == (3,)
    # It passes gymnasium's checker too, and its spec rebuilds the same env
    from gymnasium.utils.env_checker import check_env
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
        remade = gym.make(env.spec)
    assert remade.spec == env.spec
    assert (remade.reset(seed=2)[0] == env.reset(seed=2)[0]).all()
    for env_id in sb3_mvrl.envs.POMDP_ENV_IDS:
        assert gym.spec(env_id).entry_point == "sb3_mvrl.envs.registration:pomdp_entry_point", env_id
    print("ok")
    """
)


@pytest.mark.parametrize("order", ["zoo_first", "sb3_mvrl_first", "sb3_mvrl_zoo"])
def test_import_order_with_rl_zoo3(order: str) -> None:
    result = subprocess.run([sys.executable, "-c", ORDER_SCRIPT, order], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")


NO_ZOO_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    import gymnasium as gym
    import sb3_mvrl

    env = gym.make("PendulumNoVel-v1")
    assert "rl_zoo3" not in sys.modules, "rl_zoo3 was imported"
    base = gym.make("Pendulum-v1")
    assert env.observation_space == base.observation_space
    obs, base_obs = env.reset(seed=3)[0], base.reset(seed=3)[0]
    steps = 0
    while True:
        # The RL Zoo's MaskVelocityWrapper: the angular velocity zeroed, the rest as the base env
        np.testing.assert_array_equal(obs, base_obs * np.array([1, 1, 0], dtype=np.float32))
        action = np.array([np.sin(steps)], dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        base_obs, base_reward, *_ = base.step(action)
        assert reward == base_reward
        steps += 1
        if terminated or truncated:
            break
    assert steps == 200 and truncated
    import rl_zoo3.wrappers
    zoo = rl_zoo3.wrappers.MaskVelocityWrapper(gym.make("Pendulum-v1"))
    np.testing.assert_array_equal(env.reset(seed=4)[0], zoo.reset(seed=4)[0])
    print("ok")
    """
)


def test_pendulum_no_vel_without_rl_zoo3() -> None:
    result = subprocess.run([sys.executable, "-c", NO_ZOO_SCRIPT], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")
