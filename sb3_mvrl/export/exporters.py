"""Export the deterministic actor of a trained MVRL model to ONNX or to a ``torch.export`` program."""

import contextlib
import inspect
import json
import logging
import os
import pickle
import shutil
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

from sb3_mvrl.export.runner import INPUT_NAMES, METADATA_KEY, OUTPUT_NAMES
from sb3_mvrl.version import __version__

# Bumped when the inputs, outputs or the metadata of the exported graphs change
FORMAT_VERSION = 1
# Name of the metadata file inside a saved program (.pt2)
PROGRAM_METADATA_FILE = f"{METADATA_KEY}.json"
# The batch size of the example inputs: 1 would specialise the exported graph to a single env
_EXAMPLE_BATCH = 2


@dataclass(frozen=True)
class ObservationNormalization:
    """
    VecNormalize's observation statistics, frozen: ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``.

    :param mean: running mean of the observations
    :param var: running variance of the observations
    :param epsilon: added to the variance
    :param clip_obs: bound of the normalized observation
    """

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip_obs: float

    @classmethod
    def from_vec_normalize(cls, vec_normalize: "VecNormalize | str | os.PathLike[str]") -> "ObservationNormalization | None":
        """
        :param vec_normalize: a VecNormalize, or the path of one saved with ``VecNormalize.save`` (the RL Zoo's
            ``vecnormalize.pkl``)
        :return: its observation statistics, or None when it does not normalize observations (``norm_obs=False``)
        """
        if isinstance(vec_normalize, (str, os.PathLike)):
            # VecNormalize.load without an env to wrap: its statistics are all that is needed
            with open(vec_normalize, "rb") as file:
                vec_normalize = pickle.load(file)
        if not isinstance(vec_normalize, VecNormalize):
            raise TypeError(
                f"vec_normalize must be a VecNormalize or the path of a saved one, got {type(vec_normalize).__name__}."
            )
        if not vec_normalize.norm_obs:
            return None
        obs_rms = vec_normalize.obs_rms
        if isinstance(obs_rms, dict):
            raise ValueError("MVRL's policies take flat Box observations: a VecNormalize of Dict observations cannot apply.")
        return cls(
            np.array(obs_rms.mean, dtype=np.float64),
            np.array(obs_rms.var, dtype=np.float64),
            float(vec_normalize.epsilon),
            float(vec_normalize.clip_obs),
        )

    def to_dict(self) -> dict[str, Any]:
        """
        :return: the statistics as JSON-ready values
        """
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "epsilon": self.epsilon, "clip_obs": self.clip_obs}


# What the exporters read of a policy: the interface that the multi-view policies of every algorithm share
POLICY_INTERFACE = ("actor_features", "actor", "history_length", "action_dim", "observation_space", "action_space")


def _policy_of(model: "BaseAlgorithm | BasePolicy") -> BasePolicy:
    policy = model.policy if isinstance(model, BaseAlgorithm) else model
    missing = [name for name in POLICY_INTERFACE if not hasattr(policy, name)]
    if not isinstance(policy, BasePolicy) or missing:
        raise TypeError(
            f"sb3_mvrl.export exports the actor of a multi-view policy (MVRL's), got {type(policy).__name__}, which has "
            f"no {', '.join(missing) or 'BasePolicy'}: pass an MVRL model or its policy. SB3's own policies are exported "
            "as SB3's documentation describes (Exporting models)."
        )
    return policy


def deterministic_action(policy: BasePolicy, features: th.Tensor) -> th.Tensor:
    """
    The action in [-1, 1] that ``predict(..., deterministic=True)`` takes: the actor's output, or, for an actor whose
    forward takes ``deterministic`` (a stochastic one, as SAC's squashed Gaussian), its mode.

    :param policy: a multi-view policy
    :param features: what ``policy.actor_features`` returned
    :return: ``(n_envs, action_dim)``
    """
    if "deterministic" in inspect.signature(policy.actor.forward).parameters:
        return policy.actor(features, deterministic=True)
    return policy.actor(features)


def _normalization_of(
    model: "BaseAlgorithm | BasePolicy", vec_normalize: "VecNormalize | str | os.PathLike[str] | bool | None"
) -> ObservationNormalization | None:
    if vec_normalize is False:
        return None
    if vec_normalize is None or vec_normalize is True:
        found = model.get_vec_normalize_env() if isinstance(model, BaseAlgorithm) else None
        if found is None:
            if vec_normalize is True:
                raise ValueError(
                    "vec_normalize=True, but the model has no VecNormalize env: pass the VecNormalize or the path of the "
                    "saved one (the RL Zoo's vecnormalize.pkl)."
                )
            return None
        vec_normalize = found
    return ObservationNormalization.from_vec_normalize(vec_normalize)


def example_inputs(policy: BasePolicy, n_envs: int = _EXAMPLE_BATCH, seed: int = 0) -> tuple[th.Tensor, ...]:
    """
    Inputs of the exported actor with random values, the windows part padding, part real steps.

    :param policy: the policy
    :param n_envs: the batch size
    :param seed: seed of the values
    :return: ``(observation, history_observations, history_actions, history_mask)`` float32 tensors
    """
    generator = th.Generator().manual_seed(seed)
    n, obs_shape = policy.history_length, tuple(policy.observation_space.shape)  # type: ignore[arg-type]
    observation = th.randn((n_envs, *obs_shape), generator=generator)
    history_observations = th.randn((n_envs, n, *obs_shape), generator=generator)
    history_actions = th.rand((n_envs, n, policy.action_dim), generator=generator) * 2 - 1
    # Env i has its first i % (n + 1) steps padding, as after an episode start
    padding = th.arange(n_envs)[:, None] % (n + 1)
    history_mask = (th.arange(n)[None, :] >= padding).float()
    history_observations *= history_mask[..., None]
    history_actions *= history_mask[..., None]
    return observation, history_observations, history_actions, history_mask


def _acting_copy(policy: BasePolicy) -> BasePolicy:
    """
    A CPU copy of the policy in evaluation mode that holds only the modules acting calls (the actor and the encoder it
    reads), so that the exported files carry no critic or target weights. Where leaving a module out would change the
    action, the whole copy is returned.
    """

    def full_copy() -> BasePolicy:
        # Rebuilt as SB3's load does, not deep-copied: a stochastic actor keeps its last action distribution, whose
        # tensors cannot be copied. A deprecated option warned when the model was built or loaded: not again here
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            duplicate = type(policy)(**policy._get_constructor_parameters())
        duplicate.load_state_dict(policy.state_dict())
        duplicate = duplicate.to("cpu")
        duplicate.set_training_mode(False)
        return duplicate

    acting = full_copy()
    inputs = example_inputs(acting)
    called: set[nn.Module] = set()
    hooks = [module.register_forward_pre_hook(lambda module, _: called.add(module)) for module in acting.modules()]
    with th.no_grad():
        expected = deterministic_action(acting, acting.actor_features(*inputs))
    for hook in hooks:
        hook.remove()
    # A module is kept where it is reached by the path to a called module (its name), or inside a called module; a
    # module shared with one that acting never calls (the GRU's input statistics, in the targets too) is kept once
    called_names = [name for name, module in acting.named_modules() if module in called]
    paths = {".".join(name.split(".")[:i]) for name in called_names for i in range(len(name.split(".")) + 1)}
    edges = [
        (parent, name, f"{path}.{name}" if path else name)
        for path, parent in acting.named_modules(remove_duplicate=False)
        for name, _ in parent.named_children()
    ]
    for parent, name, path in edges:
        if path not in paths and not any(path.startswith(f"{called_name}.") for called_name in called_names if called_name):
            parent._modules[name] = None
    try:
        with th.no_grad():
            if th.equal(deterministic_action(acting, acting.actor_features(*inputs)), expected):
                return acting
    except (AttributeError, TypeError):
        pass
    return full_copy()


class ExportableActor(nn.Module):
    """
    The deterministic actor of a multi-view policy (:class:`~sb3_mvrl.MultiViewPolicy`, or that of any algorithm of
    the package that shares its interface) as a module of plain tensors, ready for ``torch.onnx.export`` and
    ``torch.export.export``: what ``predict(..., deterministic=True)`` computes for one step, with the history
    windows as explicit inputs and outputs instead of its ``state``.

    Inputs (float32), the windows laid out as ``predict``'s ``state`` (oldest step first, padding before the real
    steps):

    - ``observation``: ``(n_envs, *obs_shape)``, the raw observation
    - ``history_observations``: ``(n_envs, history_length, *obs_shape)``
    - ``history_actions``: ``(n_envs, history_length, action_dim)``, scaled to [-1, 1]
    - ``history_mask``: ``(n_envs, history_length)``, 1.0 for a real step, 0.0 for padding

    Outputs:

    - ``action``: ``(n_envs, *action_shape)``, in the env's bounds (unscaled), as ``predict`` returns it
    - ``scaled_action``: ``(n_envs, action_dim)``, in [-1, 1]: what the window stores
    - ``window_observation``: ``(n_envs, *obs_shape)``, the observation as the policy read it (normalized with the
      VecNormalize statistics when they are part of the export): what the window stores

    With VecNormalize statistics only the current observation is normalized here; the window holds observations
    that already were (its padding stays zeros), so :class:`~sb3_mvrl.export.runner.PolicyRunner` pushes
    ``window_observation`` and ``scaled_action`` as the newest step after each call.

    :param policy: the policy (a copy is exported: the policy itself is not changed)
    :param normalization: VecNormalize's observation statistics, or None when the model was trained without them
    """

    def __init__(self, policy: BasePolicy, normalization: ObservationNormalization | None = None):
        super().__init__()
        policy = _policy_of(policy)
        self.policy = _acting_copy(policy)
        self.history_length = int(policy.history_length)
        self.observation_shape: tuple[int, ...] = tuple(int(d) for d in policy.observation_space.shape)  # type: ignore[union-attr]
        self.action_shape: tuple[int, ...] = tuple(int(d) for d in policy.action_space.shape)  # type: ignore[union-attr]
        self.action_dim = int(policy.action_dim)
        self.normalization = normalization
        low, high = policy.action_space.low, policy.action_space.high  # type: ignore[attr-defined]
        self.register_buffer("action_low", th.as_tensor(np.asarray(low, dtype=np.float32).reshape(-1)))
        self.register_buffer("action_high", th.as_tensor(np.asarray(high, dtype=np.float32).reshape(-1)))
        if normalization is not None:
            if normalization.mean.shape != self.observation_shape:
                raise ValueError(
                    f"The VecNormalize statistics are for observations of shape {normalization.mean.shape}, the policy "
                    f"takes {self.observation_shape}: pass the VecNormalize the model was trained with."
                )
            std = np.sqrt(normalization.var + normalization.epsilon)
            self.register_buffer("obs_mean", th.as_tensor(normalization.mean.astype(np.float32)))
            self.register_buffer("obs_std", th.as_tensor(std.astype(np.float32)))

    def metadata(self) -> dict[str, Any]:
        """
        :return: what the exported files record about the actor (JSON-ready): shapes, action bounds, normalization
        """
        return {
            "format_version": FORMAT_VERSION,
            "sb3_mvrl_version": __version__,
            "inputs": list(INPUT_NAMES),
            "outputs": list(OUTPUT_NAMES),
            "history_length": self.history_length,
            "observation_shape": list(self.observation_shape),
            "action_shape": list(self.action_shape),
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "normalization": None if self.normalization is None else self.normalization.to_dict(),
        }

    def forward(
        self,
        observation: th.Tensor,
        history_observations: th.Tensor,
        history_actions: th.Tensor,
        history_mask: th.Tensor,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param observation: ``(n_envs, *obs_shape)``
        :param history_observations: ``(n_envs, history_length, *obs_shape)``
        :param history_actions: ``(n_envs, history_length, action_dim)``
        :param history_mask: ``(n_envs, history_length)``
        :return: ``(action, scaled_action, window_observation)``
        """
        observation = observation.float()
        if self.normalization is not None:
            clip = self.normalization.clip_obs
            observation = th.clamp((observation - self.obs_mean) / self.obs_std, -clip, clip)
        features = self.policy.actor_features(observation, history_observations, history_actions, history_mask)
        scaled_action = deterministic_action(self.policy, features)
        # BasePolicy.unscale_action, from [-1, 1] to the env's bounds
        action = self.action_low + 0.5 * (scaled_action + 1.0) * (self.action_high - self.action_low)
        return action.reshape(-1, *self.action_shape), scaled_action, observation


def make_exportable(
    model: "BaseAlgorithm | BasePolicy", vec_normalize: "VecNormalize | str | os.PathLike[str] | bool | None" = None
) -> ExportableActor:
    """
    The module that :func:`export_onnx` and :func:`export_program` export.

    :param model: an MVRL model, or its policy
    :param vec_normalize: the VecNormalize whose observation statistics the model was trained with, or the path of a
        saved one (the RL Zoo's ``vecnormalize.pkl``); None: the model's own VecNormalize env if it has one (a model
        loaded without its env has none), else no normalization; False: no normalization
    :return: the module, in evaluation mode, on the CPU
    """
    return ExportableActor(_policy_of(model), _normalization_of(model, vec_normalize)).eval()


def _dynamic_shapes() -> tuple[dict[int, Any], ...]:
    batch = th.export.Dim("n_envs")
    return tuple({0: batch} for _ in INPUT_NAMES)


@contextlib.contextmanager
def _quiet_export() -> Iterator[None]:
    """While exporting: no argument checks in torch distributions, and silence about the exporters' own internals."""
    # The ONNX exporter logs a warning per torchvision operator it cannot register (torchvision is not needed)
    logger = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = logger.level
    logger.setLevel(logging.ERROR)
    # A stochastic actor (SAC's) builds a torch distribution, whose argument checks depend on the values, which a
    # traced graph cannot hold; the mode it is exported with reads the mean only
    validate_args = th.distributions.Distribution._validate_args
    th.distributions.Distribution.set_default_validate_args(False)
    try:
        with warnings.catch_warnings():
            # nn.GRU refreshes its list of weights whenever export swaps them, which torch.export reports
            warnings.filterwarnings("ignore", message=r"The tensor attributes .*_flat_weights.* were assigned during export")
            warnings.filterwarnings(
                "ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated", category=FutureWarning
            )
            # The ONNX exporter runs graphs that torch.export wrote with an API it deprecates
            warnings.filterwarnings("ignore", message=r"_check_is_size will be removed")
            # Every input has the n_envs dimension, which the ONNX graph names once
            warnings.filterwarnings("ignore", message=r"# The axis name: n_envs will not be used")
            yield
    finally:
        logger.setLevel(level)
        th.distributions.Distribution.set_default_validate_args(validate_args)


def export_onnx(
    model: "BaseAlgorithm | BasePolicy",
    path: "str | os.PathLike[str]",
    vec_normalize: "VecNormalize | str | os.PathLike[str] | bool | None" = None,
    opset_version: int = 18,
    check: bool = True,
) -> Path:
    """
    Write the deterministic actor as an ONNX graph (see :class:`ExportableActor` for its inputs and outputs), with
    a dynamic ``n_envs`` dimension. It is exported with ``torch.onnx.export(..., dynamo=True)``, which needs the
    ``onnx`` and ``onnxscript`` packages (``pip install sb3-mvrl[export]``). The file's metadata (key
    ``"sb3_mvrl"``, JSON) records the shapes, the action bounds and the normalization statistics.

    :param model: an MVRL model, or its policy
    :param path: the ``.onnx`` file to write
    :param vec_normalize: see :func:`make_exportable`
    :param opset_version: the ONNX opset (18 or later: the GRU and LayerNormalization need 17, the exporter 18)
    :param check: when onnxruntime is installed, run the graph on example inputs and raise if its outputs differ from
        the module's by more than 1e-4
    :return: the path written
    """
    try:
        import onnxscript  # noqa: F401  (the exporter's translation library)
    except ImportError as error:
        raise ImportError("export_onnx needs onnx and onnxscript: pip install sb3-mvrl[export]") from error
    actor = make_exportable(model, vec_normalize)
    inputs = example_inputs(actor.policy)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with th.no_grad(), _quiet_export():
        program = th.onnx.export(
            actor,
            inputs,
            dynamo=True,
            dynamic_shapes=_dynamic_shapes(),
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
            opset_version=opset_version,
            verbose=False,
        )
    assert program is not None
    program.model.metadata_props[METADATA_KEY] = json.dumps(actor.metadata())
    program.model.doc_string = f"Deterministic actor of an MVRL policy, exported by sb3_mvrl {__version__}."
    program.save(path, external_data=False)
    if check:
        _check_onnx(path, actor)
    return path


def _check_onnx(path: Path, actor: ExportableActor) -> None:
    try:
        import onnxruntime
    except ImportError:
        return
    session = onnxruntime.InferenceSession(os.fspath(path), providers=["CPUExecutionProvider"])
    # Another batch size than the export's: the n_envs dimension is dynamic
    inputs = example_inputs(actor.policy, n_envs=_EXAMPLE_BATCH + 1, seed=1)
    outputs = session.run(list(OUTPUT_NAMES), {name: x.numpy() for name, x in zip(INPUT_NAMES, inputs, strict=True)})
    with th.no_grad():
        expected = actor(*inputs)
    for name, output, reference in zip(OUTPUT_NAMES, outputs, expected, strict=True):
        if output.shape != tuple(reference.shape) or not np.allclose(output, reference.numpy(), rtol=1e-4, atol=1e-4):
            raise RuntimeError(
                f"The ONNX graph written to {path} gives another {name} than the policy (largest difference "
                f"{np.abs(output - reference.numpy()).max()}): please report it, with the policy's settings."
            )


def export_program(
    model: "BaseAlgorithm | BasePolicy",
    path: "str | os.PathLike[str] | None" = None,
    vec_normalize: "VecNormalize | str | os.PathLike[str] | bool | None" = None,
) -> th.export.ExportedProgram:
    """
    Export the deterministic actor with ``torch.export`` (TorchScript is deprecated in this PyTorch), with the
    inputs and outputs of :class:`ExportableActor` and a dynamic ``n_envs`` dimension, and save it as a ``.pt2``
    file with its metadata (:func:`load_program` reads both back). The program runs without sb3_mvrl or SB3 (torch
    alone), and can be compiled ahead of time for C++ (``torch._inductor.aoti_compile_and_package``).

    :param model: an MVRL model, or its policy
    :param path: the ``.pt2`` file to write, or None to only return the program
    :param vec_normalize: see :func:`make_exportable`
    :return: the exported program
    """
    actor = make_exportable(model, vec_normalize)
    with th.no_grad(), _quiet_export():
        program = th.export.export(actor, example_inputs(actor.policy), dynamic_shapes=_dynamic_shapes())
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        th.export.save(program, path, extra_files={PROGRAM_METADATA_FILE: json.dumps(actor.metadata())})
    return program


class ProgramActor:
    """
    A saved ``torch.export`` program of the actor as a function of numpy arrays, which
    :class:`~sb3_mvrl.export.runner.PolicyRunner` can run.

    :param program: the program
    :param metadata: what :meth:`ExportableActor.metadata` recorded
    """

    def __init__(self, program: th.export.ExportedProgram, metadata: dict[str, Any]):
        self.program = program
        self.module = program.module()
        self.metadata = metadata
        self.history_length = int(metadata["history_length"])
        self.observation_shape = tuple(metadata["observation_shape"])
        self.action_dim = int(np.prod(metadata["action_shape"]))

    def __call__(
        self, observation: np.ndarray, history_observations: np.ndarray, history_actions: np.ndarray, history_mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        :param observation: ``(n_envs, *obs_shape)``
        :param history_observations: ``(n_envs, history_length, *obs_shape)``
        :param history_actions: ``(n_envs, history_length, action_dim)``
        :param history_mask: ``(n_envs, history_length)``
        :return: ``(action, scaled_action, window_observation)`` as numpy arrays
        """
        inputs = (observation, history_observations, history_actions, history_mask)
        with th.no_grad():
            outputs = self.module(*(th.as_tensor(np.asarray(x, dtype=np.float32)) for x in inputs))
        return tuple(output.numpy() for output in outputs)  # type: ignore[return-value]


def load_program(path: "str | os.PathLike[str]") -> ProgramActor:
    """
    Load a program saved by :func:`export_program`.

    :param path: the ``.pt2`` file
    :return: the actor, callable on numpy arrays; its ``module`` attribute is the ``nn.Module`` of tensors
    """
    extra_files = {PROGRAM_METADATA_FILE: ""}
    program = th.export.load(path, extra_files=extra_files)
    if not extra_files[PROGRAM_METADATA_FILE]:
        raise ValueError(f"{path} holds no {PROGRAM_METADATA_FILE}: it was not saved by sb3_mvrl.export.export_program.")
    return ProgramActor(program, json.loads(extra_files[PROGRAM_METADATA_FILE]))


def copy_runner(folder: "str | os.PathLike[str]") -> Path:
    """
    Copy the numpy runner (``sb3_mvrl/export/runner.py``, which needs numpy and onnxruntime only) into ``folder``, to
    ship it with an exported ``.onnx`` file to a machine without torch.

    :param folder: the destination folder (created if needed)
    :return: the path of the copy, ``folder/mvrl_runner.py``
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return Path(shutil.copyfile(Path(__file__).with_name("runner.py"), folder / "mvrl_runner.py"))
