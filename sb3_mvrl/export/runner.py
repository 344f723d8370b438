"""
Run an exported MVRL policy with numpy alone: :class:`PolicyRunner` keeps each env's history window between steps,
with the rules of ``MultiViewPolicy.predict``.

This module imports numpy only (onnxruntime when it loads an ONNX file), so it can be copied next to an exported
policy and run where neither torch nor sb3_mvrl is installed (``sb3_mvrl.export.copy_runner`` copies it).
"""

import json
import os
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

INPUT_NAMES = ("observation", "history_observations", "history_actions", "history_mask")
OUTPUT_NAMES = ("action", "scaled_action", "window_observation")
# Key of the JSON description that the exporters store with the graph (ONNX metadata, extra file of a .pt2)
METADATA_KEY = "sb3_mvrl"

# The exported actor: the four inputs in, the three outputs out, as numpy arrays
ActorFunction = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class Windows(NamedTuple):
    """
    The history windows of every env, oldest step first: the ``state`` that ``MultiViewPolicy.predict`` takes and
    returns, with the same layout.

    :param observations: ``(n_envs, history_length, *obs_shape)``, the observations as the policy read them
        (normalized where the export holds VecNormalize statistics)
    :param actions: ``(n_envs, history_length, action_dim)``, the actions scaled to [-1, 1]
    :param mask: ``(n_envs, history_length)``, 1.0 for a real step, 0.0 for padding
    """

    observations: np.ndarray
    actions: np.ndarray
    mask: np.ndarray


class OnnxActor:
    """
    An exported ONNX actor run by onnxruntime, as a function of numpy arrays.

    :param model: path of the ``.onnx`` file, or an ``onnxruntime.InferenceSession`` of it
    :param providers: onnxruntime execution providers (default: the CPU)
    """

    def __init__(self, model: "str | os.PathLike[str] | Any", providers: list[str] | None = None):
        if isinstance(model, (str, os.PathLike)):
            try:
                import onnxruntime
            except ImportError as error:
                raise ImportError(
                    "Running an ONNX policy needs onnxruntime: pip install onnxruntime (or sb3-mvrl[export])."
                ) from error
            model = onnxruntime.InferenceSession(os.fspath(model), providers=providers or ["CPUExecutionProvider"])
        self.session = model
        inputs = {node.name: node for node in model.get_inputs()}
        outputs = [node.name for node in model.get_outputs()]
        if sorted(inputs) != sorted(INPUT_NAMES) or sorted(outputs) != sorted(OUTPUT_NAMES):
            raise ValueError(
                f"The ONNX graph has inputs {sorted(inputs)} and outputs {outputs}, not those of an MVRL actor "
                f"({list(INPUT_NAMES)} and {list(OUTPUT_NAMES)}): export it with sb3_mvrl.export.export_onnx."
            )
        history_shape = inputs["history_observations"].shape
        self.history_length = int(history_shape[1])
        self.observation_shape = tuple(int(d) for d in history_shape[2:])
        self.action_dim = int(inputs["history_actions"].shape[2])
        self.metadata: dict[str, Any] = json.loads(model.get_modelmeta().custom_metadata_map.get(METADATA_KEY, "{}"))

    def __call__(
        self, observation: np.ndarray, history_observations: np.ndarray, history_actions: np.ndarray, history_mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        :param observation: ``(n_envs, *obs_shape)`` float32
        :param history_observations: ``(n_envs, history_length, *obs_shape)`` float32
        :param history_actions: ``(n_envs, history_length, action_dim)`` float32
        :param history_mask: ``(n_envs, history_length)`` float32
        :return: the action in the env's bounds, the action scaled to [-1, 1] and the observation as the window
            stores it
        """
        feeds = dict(zip(INPUT_NAMES, (observation, history_observations, history_actions, history_mask), strict=True))
        action, scaled_action, window_observation = self.session.run(list(OUTPUT_NAMES), feeds)
        return action, scaled_action, window_observation


class PolicyRunner:
    """
    Act with an exported MVRL actor in ``n_envs`` envs at once, keeping each env's history window between steps
    exactly as ``MultiViewPolicy.predict`` does with its ``state``:

    1. where ``episode_start`` is true, the env's window is cleared (all padding) before acting;
    2. the actor acts on the current observation and the windows, which end at the previous step;
    3. the observation, as the actor read it (normalized where the export holds VecNormalize statistics), and the
       action scaled to [-1, 1] are pushed as the newest step of each window, with mask 1.

    The windows start as padding, as ``predict(state=None)``. The actions returned are in the env's own bounds, as
    ``predict`` returns them.

    :param model: path of an ``.onnx`` file made by ``sb3_mvrl.export.export_onnx``, an
        ``onnxruntime.InferenceSession`` of one, or any function of the four inputs (numpy arrays) that returns
        the three outputs (``action``, ``scaled_action``, ``window_observation``) and has the attributes
        ``history_length``, ``observation_shape`` and ``action_dim`` (``sb3_mvrl.export.load_program`` returns one)
    :param n_envs: number of envs stepped together (the leading dimension of every observation)
    :param providers: onnxruntime execution providers, when ``model`` is a path (default: the CPU)
    :param allow_non_finite: let NaN and infinite observations into the windows instead of raising, as the model's
        ``allow_non_finite`` does for ``predict`` (the backends then differ: onnxruntime's GRU returns numbers for NaN)
    """

    def __init__(
        self,
        model: "str | os.PathLike[str] | Any",
        n_envs: int = 1,
        providers: list[str] | None = None,
        allow_non_finite: bool = False,
    ):
        self.allow_non_finite = allow_non_finite
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive int, got {n_envs!r}.")
        if isinstance(model, (str, os.PathLike)) or hasattr(model, "get_inputs"):
            model = OnnxActor(model, providers=providers)
        missing = [name for name in ("history_length", "observation_shape", "action_dim") if not hasattr(model, name)]
        if not callable(model) or missing:
            raise TypeError(
                f"model must be an .onnx path, an onnxruntime.InferenceSession or a function with the attributes "
                f"history_length, observation_shape and action_dim; got {type(model).__name__} without {missing}."
            )
        self.actor: ActorFunction = model
        self.n_envs = int(n_envs)
        self.history_length = int(model.history_length)
        self.observation_shape: tuple[int, ...] = tuple(int(d) for d in model.observation_shape)
        self.action_dim = int(model.action_dim)
        self.reset()

    @property
    def windows(self) -> Windows:
        """A copy of the current windows, laid out as ``predict``'s ``state``."""
        return Windows(self._observations.copy(), self._actions.copy(), self._mask.copy())

    def reset(self, episode_start: np.ndarray | None = None) -> None:
        """
        Clear windows: every env's, or those where ``episode_start`` is true.

        :param episode_start: ``(n_envs,)`` booleans, or None for all envs
        """
        if episode_start is None:
            n, shape = self.history_length, self.observation_shape
            self._observations = np.zeros((self.n_envs, n, *shape), dtype=np.float32)
            self._actions = np.zeros((self.n_envs, n, self.action_dim), dtype=np.float32)
            self._mask = np.zeros((self.n_envs, n), dtype=np.float32)
            return
        starts = self._check_episode_start(episode_start)
        self._observations[starts] = 0.0
        self._actions[starts] = 0.0
        self._mask[starts] = 0.0

    def _check_episode_start(self, episode_start: Any) -> np.ndarray:
        # The rule of sb3_mvrl.common.history.check_episode_start, written again so that this module needs numpy only
        starts = np.asarray(episode_start)
        if starts.size != self.n_envs:
            other = f", or create the runner with n_envs={starts.size}" if starts.size > 0 else ""
            raise ValueError(
                f"episode_start must have one entry per env, shape ({self.n_envs},), got shape {starts.shape}: pass the "
                f"dones of the previous step (all True at the start){other}."
            )
        numeric = np.issubdtype(starts.dtype, np.number) and np.isin(starts, (0, 1)).all()
        if starts.dtype != np.bool_ and not numeric:
            raise ValueError(
                f"episode_start must be booleans (or numbers that are exactly 0 or 1), got {starts.reshape(-1).tolist()!r}: "
                "pass the dones of the previous step, e.g. np.array([True, False])."
            )
        return starts.reshape(self.n_envs).astype(bool)

    def _check_observation(self, observation: Any) -> tuple[np.ndarray, bool]:
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape == (self.n_envs, *self.observation_shape):
            return self._check_finite(obs), True
        if self.n_envs == 1 and obs.shape == self.observation_shape:
            return self._check_finite(obs[None]), False
        single = f" (or {self.observation_shape} for a single env)" if self.n_envs == 1 else ""
        hint = (
            f"create the runner with n_envs={obs.shape[0]}"
            if obs.shape[1:] == self.observation_shape
            else "pass the observation the policy was trained on (the same wrappers, flattened), one row per env"
        )
        raise ValueError(
            f"observation must have shape (n_envs, *obs_shape) = {(self.n_envs, *self.observation_shape)}{single}, "
            f"got {obs.shape}: {hint}."
        )

    def _check_finite(self, obs: np.ndarray) -> np.ndarray:
        # As predict(): one bad value would spread over a whole window (onnxruntime's GRU even turns NaN into numbers)
        finite = np.isfinite(obs).reshape(obs.shape[0], -1)
        if self.allow_non_finite or finite.all():
            return obs
        parts = [
            f"env {env}, dimensions {np.flatnonzero(~finite[env]).tolist()}" for env in np.flatnonzero(~finite.all(axis=1))
        ]
        raise ValueError(
            f"non-finite observation (NaN or infinity) in {'; '.join(parts)}: one bad value would spread over the "
            "next steps of the window. Fix the sensor or the wrapper that produces it, or create the runner with "
            "allow_non_finite=True if NaN are meant."
        )

    def step(self, observation: np.ndarray, episode_start: np.ndarray | None = None) -> np.ndarray:
        """
        The actions for the current observations; the windows then end at this step.

        :param observation: ``(n_envs, *obs_shape)``, as the VecEnv returns it (raw: normalization, if the model was
            trained with VecNormalize, is part of the export); ``obs_shape`` alone when ``n_envs`` is 1
        :param episode_start: ``(n_envs,)`` booleans (or numbers exactly 0 or 1): where true, the env's window is
            cleared before acting (the dones
            of the previous step; all True at the start of the first episode, or call :meth:`reset`). None: no env
            starts an episode
        :return: ``(n_envs, action_dim)`` actions in the env's bounds (``(action_dim,)`` for an observation without
            the n_envs dimension)
        """
        obs, vectorized = self._check_observation(observation)
        if episode_start is not None:
            self.reset(self._check_episode_start(episode_start))
        action, scaled_action, window_observation = self.actor(obs, self._observations, self._actions, self._mask)
        window_observation = np.asarray(window_observation, dtype=np.float32).reshape(obs.shape)
        scaled_action = np.asarray(scaled_action, dtype=np.float32).reshape(self.n_envs, 1, self.action_dim)
        self._observations = np.concatenate([self._observations[:, 1:], window_observation[:, None]], axis=1)
        self._actions = np.concatenate([self._actions[:, 1:], scaled_action], axis=1)
        self._mask = np.concatenate([self._mask[:, 1:], np.ones((self.n_envs, 1), dtype=np.float32)], axis=1)
        action = np.asarray(action)
        return action if vectorized else action[0]
