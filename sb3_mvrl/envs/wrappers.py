"""Observation wrappers that turn a fully observed task into a partially observed one."""

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


@dataclass(frozen=True)
class ObservationLayout:
    """
    Which dimensions of a flat observation are positions and which are velocities.

    Dimensions listed in neither (e.g. Ant's contact forces) are kept by both ``RemovePosition`` and ``RemoveVelocity``.

    :param size: Number of dimensions of the observation the layout describes
    :param position: Indices of the position (angle) dimensions
    :param velocity: Indices of the velocity dimensions
    """

    size: int
    position: tuple[int, ...]
    velocity: tuple[int, ...]


# Layouts for the default options of the base tasks. MuJoCo v5 envs also expose ``observation_structure``,
# which ``observation_layout`` prefers because it follows non-default options; Pendulum exposes nothing.
OBSERVATION_LAYOUTS: dict[str, ObservationLayout] = {
    "HalfCheetah-v5": ObservationLayout(17, tuple(range(0, 8)), tuple(range(8, 17))),
    "Hopper-v5": ObservationLayout(11, tuple(range(0, 5)), tuple(range(5, 11))),
    "Walker2d-v5": ObservationLayout(17, tuple(range(0, 8)), tuple(range(8, 17))),
    # 27-104 are contact forces (cfrc_ext), neither position nor velocity
    "Ant-v5": ObservationLayout(105, tuple(range(0, 13)), tuple(range(13, 27))),
    # (cos(theta), sin(theta), theta_dot)
    "Pendulum-v1": ObservationLayout(3, (0, 1), (2,)),
}


def _env_name(env: gym.Env) -> str:
    spec = env.unwrapped.spec
    return spec.id if spec is not None else type(env.unwrapped).__name__


def _check_flat_box(env: gym.Env, wrapper_name: str) -> spaces.Box:
    space = env.observation_space
    if not isinstance(space, spaces.Box):
        raise TypeError(
            f"{wrapper_name} needs a Box observation space, but {_env_name(env)} has {space}. "
            "Use an env with a 1-D Box observation space (e.g. apply gymnasium.wrappers.FlattenObservation first)."
        )
    if len(space.shape) != 1:
        raise ValueError(
            f"{wrapper_name} needs a 1-D Box observation space, but {_env_name(env)} has shape {space.shape}. "
            "Flatten it first, e.g. with gymnasium.wrappers.FlattenObservation."
        )
    return space


def observation_layout(env: gym.Env) -> ObservationLayout | None:
    """
    Find the position/velocity layout of an env's (flat) observation.

    Uses ``env.unwrapped.observation_structure`` (Gymnasium MuJoCo v5) when present, otherwise the
    ``OBSERVATION_LAYOUTS`` table keyed by ``env.unwrapped.spec.id``. A layout is only returned if its size matches
    ``env.observation_space``, so a wrapper below that already changed the observation is not misread.

    :param env: The environment (possibly wrapped)
    :return: The layout, or None when it is unknown
    """
    space = env.observation_space
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        return None
    size = space.shape[0]
    structure = getattr(env.unwrapped, "observation_structure", None)
    if isinstance(structure, dict) and "qpos" in structure and "qvel" in structure:
        # The observation concatenates the blocks in the dict's order; "skipped_qpos" is not part of it
        offsets: dict[str, tuple[int, ...]] = {}
        start = 0
        for key, length in structure.items():
            if key == "skipped_qpos":
                continue
            offsets[key] = tuple(range(start, start + int(length)))
            start += int(length)
        if start == size:
            # Humanoid's "cvel" (each body's centre-of-mass velocity) is velocity too: NoVel without it would keep
            # 78 velocity dimensions
            return ObservationLayout(size, offsets["qpos"], offsets["qvel"] + offsets.get("cvel", ()))
        return None
    spec = env.unwrapped.spec
    if spec is not None and spec.id in OBSERVATION_LAYOUTS:
        layout = OBSERVATION_LAYOUTS[spec.id]
        if layout.size == size:
            return layout
    return None


def _check_probability(p: Any, wrapper_name: str) -> float:
    if isinstance(p, bool) or not isinstance(p, numbers.Real):
        raise TypeError(f"{wrapper_name}: p must be a number in [0, 1], got {p!r}")
    if not 0.0 <= p <= 1.0:  # also rejects NaN
        raise ValueError(f"{wrapper_name}: p must be a probability in [0, 1], got {p}")
    return float(p)


def _widen_to_zero(space: spaces.Box) -> spaces.Box:
    # Zeroed dimensions must stay inside the space even when a bound excludes 0
    low = np.minimum(space.low, 0).astype(space.dtype)
    high = np.maximum(space.high, 0).astype(space.dtype)
    return spaces.Box(low=low, high=high, shape=space.shape, dtype=space.dtype)  # type: ignore[arg-type]


def _check_indices(indices: Any, size: int, wrapper_name: str, verb: str) -> list[int]:
    """
    :param indices: the indices a wrapper was given
    :param size: number of dimensions of the observation
    :param wrapper_name: the wrapper's name, for the error messages
    :param verb: what the wrapper does to the dimensions (``"remove"``, ``"zero"``), for the error messages
    :return: the indices as a list of distinct ints in ``[0, size)``
    """
    if isinstance(indices, (str, bytes)) or not isinstance(indices, (Sequence, np.ndarray)):
        raise TypeError(f"{wrapper_name}: indices must be a sequence of ints, got {indices!r}")
    flat = np.asarray(indices).ravel() if isinstance(indices, np.ndarray) else list(indices)
    checked: list[int] = []
    for index in flat:
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (numbers.Integral, np.integer)):
            raise TypeError(f"{wrapper_name}: indices must be ints, got {index!r} in {indices!r}")
        if not 0 <= index < size:
            raise ValueError(f"{wrapper_name}: index {index} is out of range for an observation of {size} dimensions")
        checked.append(int(index))
    if not checked:
        raise ValueError(
            f"{wrapper_name}: indices is empty, so the wrapper would {verb} nothing: pass the dimensions to {verb}"
        )
    if len(set(checked)) != len(checked):
        raise ValueError(f"{wrapper_name}: indices contain duplicates: {checked}")
    return checked


class _DropDimensions(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """
    Remove some dimensions of a flat Box observation (the observation space shrinks accordingly).

    :param env: Environment with a 1-D Box observation space
    :param indices: Indices of the dimensions to remove
    """

    def __init__(self, env: gym.Env, indices: Sequence[int] | np.ndarray) -> None:
        name = type(self).__name__
        space = _check_flat_box(env, name)
        size = space.shape[0]
        removed = _check_indices(indices, size, name, "remove")
        if len(removed) == size:
            raise ValueError(f"{name}: indices would remove all {size} dimensions of the observation")

        # Record the resolved indices so that ``env.spec`` can rebuild the same wrapper
        gym.utils.RecordConstructorArgs.__init__(self, indices=tuple(sorted(removed)))
        gym.ObservationWrapper.__init__(self, env)
        self.indices: tuple[int, ...] = tuple(sorted(removed))
        self.kept_indices: tuple[int, ...] = tuple(sorted(set(range(size)) - set(removed)))
        keep = np.array(self.kept_indices, dtype=np.intp)
        self._keep = keep
        self.observation_space = spaces.Box(
            low=space.low[keep],
            high=space.high[keep],
            shape=(len(keep),),
            dtype=space.dtype,  # type: ignore[arg-type]
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """
        Keep only the remaining dimensions.

        :param observation: Observation of the wrapped env
        :return: The observation without the removed dimensions (a copy)
        """
        return np.asarray(observation)[self._keep]

    def __str__(self) -> str:
        return f"<{type(self).__name__}(indices={self.indices}){self.env}>"


class ZeroDimensions(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """
    Zero some dimensions of a flat Box observation at every step (and at reset); the observation keeps its shape.

    It is what the RL Zoo's ``MaskVelocityWrapper`` does for its ``NoVel`` ids (the observation multiplied by a
    0/1 mask), as a wrapper whose parameters ``env.spec`` records: ``gym.make(env.spec)`` rebuilds the same env,
    which a function given to ``gymnasium.wrappers.TransformObservation`` does not allow.

    :param env: Environment with a 1-D Box observation space
    :param indices: Indices of the dimensions to zero
    """

    def __init__(self, env: gym.Env, indices: Sequence[int] | np.ndarray) -> None:
        name = type(self).__name__
        space = _check_flat_box(env, name)
        zeroed = tuple(sorted(_check_indices(indices, space.shape[0], name, "zero")))
        gym.utils.RecordConstructorArgs.__init__(self, indices=zeroed)
        gym.ObservationWrapper.__init__(self, env)
        self.indices: tuple[int, ...] = zeroed
        self._mask = np.ones(space.shape, dtype=space.dtype)
        self._mask[list(zeroed)] = 0
        # The zeroed dimensions must stay inside the space where a bound excludes 0; the others are unchanged
        low, high = space.low.copy(), space.high.copy()
        low[list(zeroed)] = np.minimum(low[list(zeroed)], 0)
        high[list(zeroed)] = np.maximum(high[list(zeroed)], 0)
        self.observation_space = spaces.Box(low=low, high=high, shape=space.shape, dtype=space.dtype)  # type: ignore[arg-type]

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """
        Zero the dimensions of ``indices``.

        :param observation: Observation of the wrapped env
        :return: The observation multiplied by the 0/1 mask (a copy)
        """
        return observation * self._mask

    def __str__(self) -> str:
        return f"<{type(self).__name__}(indices={self.indices}){self.env}>"


def _layout_indices(env: gym.Env, part: str, wrapper_name: str) -> tuple[int, ...]:
    _check_flat_box(env, wrapper_name)
    layout = observation_layout(env)
    if layout is None:
        raise ValueError(
            f"{wrapper_name}: the {part} dimensions of {_env_name(env)} (observation space {env.observation_space}) "
            f"are not known: pass indices=... with the dimensions to remove."
        )
    return getattr(layout, part)


class RemoveVelocity(_DropDimensions):
    """
    Drop the velocity dimensions of the observation.

    :param env: Environment with a 1-D Box observation space
    :param indices: Dimensions to remove. By default the velocity dimensions given by
        ``env.unwrapped.observation_structure`` (MuJoCo v5) or by ``OBSERVATION_LAYOUTS``;
        required for any other env.
    """

    def __init__(self, env: gym.Env, indices: Sequence[int] | np.ndarray | None = None) -> None:
        if indices is None:
            indices = _layout_indices(env, "velocity", type(self).__name__)
        super().__init__(env, indices)


class RemovePosition(_DropDimensions):
    """
    Drop the position (and angle) dimensions of the observation.

    :param env: Environment with a 1-D Box observation space
    :param indices: Dimensions to remove. By default the position dimensions given by
        ``env.unwrapped.observation_structure`` (MuJoCo v5) or by ``OBSERVATION_LAYOUTS``;
        required for any other env.
    """

    def __init__(self, env: gym.Env, indices: Sequence[int] | np.ndarray | None = None) -> None:
        if indices is None:
            indices = _layout_indices(env, "position", type(self).__name__)
        super().__init__(env, indices)


class _CorruptObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """
    Base class for wrappers that corrupt observations at random.

    The draws come from a generator owned by the wrapper and re-seeded by ``reset(seed=...)``, so the same seed
    gives the same corrupted episode. It is separate from the env's ``np_random``: drawing from that one would
    shift the env's own stream and so change its later initial states compared with the uncorrupted env.
    The observation returned by ``reset`` is corrupted like any other.

    :param env: Environment with a 1-D Box observation space
    """

    # Mixed into the seed so that stacked corruptions of different kinds do not share a stream
    _stream_key: int = 0

    def __init__(self, env: gym.Env) -> None:
        gym.ObservationWrapper.__init__(self, env)
        self._rng: np.random.Generator = np.random.default_rng()

    @property
    def corruption_rng(self) -> np.random.Generator:
        """The generator used for the corruption draws (seeded by ``reset(seed=...)``)."""
        return self._rng

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Reset the env and, if ``seed`` is given, re-seed the corruption generator.

        :param seed: Seed for the env and for the corruption draws
        :param options: Passed on to the env
        :return: The (corrupted) first observation and the info dict
        """
        # Reset the env first so that an invalid seed is reported by gymnasium
        observation, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(self._stream_key,)))
        return self.observation(observation), info


class _ZeroWithProbability(_CorruptObservation):
    """
    Base class for the corruptions that zero (part of) the observation with probability ``p`` per step.

    :param env: Environment with a 1-D Box observation space
    :param p: Probability of zeroing
    """

    def __init__(self, env: gym.Env, p: float) -> None:
        space = _check_flat_box(env, type(self).__name__)
        p = _check_probability(p, type(self).__name__)
        gym.utils.RecordConstructorArgs.__init__(self, p=p)
        super().__init__(env)
        self.p = p
        if p > 0:
            self.observation_space = _widen_to_zero(space)

    def __str__(self) -> str:
        return f"<{type(self).__name__}(p={self.p}){self.env}>"


class Flicker(_ZeroWithProbability):
    """
    Replace the whole observation with zeros with probability ``p`` at each step (and at reset).

    :param env: Environment with a 1-D Box observation space
    :param p: Probability that an observation is blanked
    """

    _stream_key = 1

    def __init__(self, env: gym.Env, p: float = 0.2) -> None:
        super().__init__(env, p)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """
        Blank the observation with probability ``p``.

        :param observation: Observation of the wrapped env
        :return: The observation, or zeros of the same shape and dtype
        """
        # Always draw, even when p is 0 or 1, so that the stream does not depend on p
        if self._rng.random() < self.p:
            return np.zeros_like(observation)
        return observation


class GaussianNoise(_CorruptObservation):
    """
    Add independent zero-mean Gaussian noise of standard deviation ``sigma`` to every dimension of the observation.

    Noise is unbounded, so for ``sigma > 0`` the observation space becomes ``(-inf, inf)``.

    :param env: Environment with a 1-D floating-point Box observation space
    :param sigma: Standard deviation of the noise, in the units of the observation
    """

    _stream_key = 2

    def __init__(self, env: gym.Env, sigma: float = 0.1) -> None:
        name = type(self).__name__
        space = _check_flat_box(env, name)
        if not np.issubdtype(space.dtype, np.floating):
            raise TypeError(f"{name} needs a floating-point observation space, but {_env_name(env)} has dtype {space.dtype}")
        if isinstance(sigma, bool) or not isinstance(sigma, numbers.Real):
            raise TypeError(f"{name}: sigma must be a non-negative number, got {sigma!r}")
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"{name}: sigma must be a finite number >= 0, got {sigma}")
        sigma = float(sigma)
        gym.utils.RecordConstructorArgs.__init__(self, sigma=sigma)
        super().__init__(env)
        self.sigma = sigma
        if sigma > 0:
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=space.shape, dtype=space.dtype)  # type: ignore[arg-type]

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """
        Add noise to every dimension.

        :param observation: Observation of the wrapped env
        :return: The noisy observation, in the dtype of the observation space
        """
        noise = self._rng.normal(0.0, self.sigma, size=np.shape(observation))
        return (observation + noise).astype(self.observation_space.dtype, copy=False)

    def __str__(self) -> str:
        return f"<{type(self).__name__}(sigma={self.sigma}){self.env}>"


class SensorMissing(_ZeroWithProbability):
    """
    Zero each dimension of the observation independently with probability ``p`` at each step (and at reset).

    :param env: Environment with a 1-D Box observation space
    :param p: Probability that a given dimension is missing at a given step
    """

    _stream_key = 3

    def __init__(self, env: gym.Env, p: float = 0.1) -> None:
        super().__init__(env, p)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """
        Zero each dimension with probability ``p``.

        :param observation: Observation of the wrapped env
        :return: A copy of the observation with the missing dimensions set to zero
        """
        missing = self._rng.random(np.shape(observation)) < self.p
        return np.where(missing, 0, observation).astype(self.observation_space.dtype, copy=False)
