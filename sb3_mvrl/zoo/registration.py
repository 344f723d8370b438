"""Runtime additions to the RL Zoo: the multi-view algorithms, their Optuna samplers and our hyperparameter files."""

import contextlib
import functools
import inspect
import os
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml
from huggingface_sb3 import EnvironmentName
from rl_zoo3 import exp_manager, hyperparams_opt, utils
from stable_baselines3 import TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_mvrl.mvrl import MVRL
from sb3_mvrl.mvsac import MVSAC
from sb3_mvrl.zoo.hyperparams_opt import convert_mvrl_params, sample_mvrl_params

# Algorithm names added to the RL Zoo. "td3_history" is TD3 on HistoryWrapper observations (the frame-stack
# baseline): a name of its own gives it its own log folder and hyperparameter file.
ZOO_ALGOS: dict[str, type[BaseAlgorithm]] = {"mvrl": MVRL, "mvsac": MVSAC, "td3_history": TD3}
# Set to a folder to use its ``{algo}.yml`` files instead of the ones shipped with sb3_mvrl
HYPERPARAMS_ENV_VAR = "SB3_MVRL_HYPERPARAMS"
_PATCHED = "_sb3_mvrl_patched"


def hyperparams_folder() -> Path:
    """
    Folder of the hyperparameter files (``mvrl.yml``, ``mvsac.yml``, ``td3.yml``, ``sac.yml``, ``td3_history.yml``).

    The top-level ``hyperparams/`` of the repository is the only copy: ``sb3_mvrl/zoo/hyperparams`` links to it
    in a checkout and holds it in a built wheel. Where links are not supported the checkout folder is found
    relative to this file. ``$SB3_MVRL_HYPERPARAMS`` overrides both.

    :return: the folder
    :raises FileNotFoundError: when no folder with an ``mvrl.yml`` is found
    """
    override = os.environ.get(HYPERPARAMS_ENV_VAR)
    if override:
        candidates = [Path(override)]
    else:
        here = Path(__file__).resolve().parent
        candidates = [Path(__file__).parent / "hyperparams", here.parents[1] / "hyperparams"]
    for folder in candidates:
        if (folder / "mvrl.yml").is_file():
            return folder.resolve()
    raise FileNotFoundError(
        f"No sb3_mvrl hyperparameter folder found (looked for mvrl.yml in {', '.join(str(c) for c in candidates)}). "
        "Run from a checkout of the repository, install a wheel built with the hyperparams package data, "
        f"set {HYPERPARAMS_ENV_VAR}=/path/to/hyperparams, or pass --conf-file."
    )


def _zoo_hyperparams_file(algo: str) -> Path:
    # Where rl-zoo3's ExperimentManager looks when no --conf-file is given
    package = Path(exp_manager.__file__).parent
    root = package if (package / "hyperparams").is_dir() else package.parent
    return root / "hyperparams" / f"{algo}.yml"


@functools.cache
def _entries(path: Path) -> frozenset[str]:
    with open(path) as file:
        return frozenset(yaml.safe_load(file) or {})


def default_config(algo: str, env_id: str) -> Path | None:
    """
    Hyperparameter file used when ``--conf-file`` is not given.

    Ours when it has an entry for ``env_id`` or when the RL Zoo has no file for ``algo`` (e.g. ``mvrl``);
    otherwise None, and the RL Zoo keeps its own tuned file (e.g. ``td3`` on ``LunarLanderContinuous-v3``).

    :param algo: the RL Zoo algorithm name
    :param env_id: the environment id
    :return: the file, or None for the RL Zoo's default
    :raises FileNotFoundError: for an algorithm that only we provide hyperparameters for, when they are missing
    """
    zoo_file = _zoo_hyperparams_file(algo)
    try:
        ours = hyperparams_folder() / f"{algo}.yml"
    except FileNotFoundError:
        if algo in ZOO_ALGOS and not zoo_file.is_file():
            raise
        warnings.warn(f"sb3_mvrl's hyperparameter files were not found: using the RL Zoo's {zoo_file}")
        return None
    if not ours.is_file():
        return None
    if not zoo_file.is_file() or EnvironmentName(env_id).gym_id in _entries(ours):
        return ours
    return None


def _record_in_wandb(namespace: Any, conf_file: str) -> None:
    # With --track, rl_zoo3.train gives W&B a copy of the arguments before the experiment manager is built
    if not getattr(namespace, "track", False) or "wandb" not in sys.modules:
        return
    run = sys.modules["wandb"].run
    if run is not None:
        run.config.update({"conf_file": conf_file}, allow_val_change=True)


def _patch_default_config() -> None:
    original = exp_manager.ExperimentManager.__init__
    if getattr(original, _PATCHED, False):
        return
    signature = inspect.signature(original)

    @functools.wraps(original)
    def __init__(self: exp_manager.ExperimentManager, *args: Any, **kwargs: Any) -> None:
        bound = signature.bind(self, *args, **kwargs)
        if bound.arguments.get("config") is None:
            config = default_config(bound.arguments["algo"], bound.arguments["env_id"])
            if config is not None:
                bound.arguments["config"] = str(config)
                # Recorded in args.yml, so that the run says which file it used
                namespace = bound.arguments["args"]
                if getattr(namespace, "conf_file", "") is None:
                    namespace.conf_file = str(config)
                    _record_in_wandb(namespace, str(config))
        original(*bound.args, **bound.kwargs)

    setattr(__init__, _PATCHED, True)
    exp_manager.ExperimentManager.__init__ = __init__  # type: ignore[method-assign]


def register() -> None:
    """
    Add MVRL, MVSAC and ``td3_history`` to the RL Zoo (algorithms, Optuna samplers, hyperparameter converters) and make
    our hyperparameter files the default. Idempotent; the RL Zoo's own files are not modified.

    The RL Zoo's modules share one ``ALGOS`` dict and one sampler dict, so updating them in place reaches
    ``train``, ``enjoy``, ``record_video`` and the experiment manager. It must happen before the RL Zoo parses
    its arguments, since ``--algo`` choices are read from ``ALGOS`` then.
    """
    utils.ALGOS.update(ZOO_ALGOS)
    # MVSAC samples the multi-view settings as MVRL does (neither samples anything of its own update)
    hyperparams_opt.HYPERPARAMS_SAMPLER.update(
        {"mvrl": sample_mvrl_params, "mvsac": sample_mvrl_params, "td3_history": hyperparams_opt.sample_td3_params}
    )
    hyperparams_opt.HYPERPARAMS_CONVERTER.update(
        {"mvrl": convert_mvrl_params, "mvsac": convert_mvrl_params, "td3_history": hyperparams_opt.convert_offpolicy_params}
    )
    _patch_default_config()


class _InferenceLoader:
    """
    Stands for an algorithm class in ``ALGOS`` while a model is loaded only to be run: the RL Zoo passes
    ``buffer_size=1`` to its own off-policy algorithms there (a list in ``enjoy`` and ``record_video``
    that cannot be extended), and this does the same for ours, instead of allocating a full replay buffer.

    :param algo_class: the algorithm class
    """

    def __init__(self, algo_class: type[BaseAlgorithm]):
        self.algo_class = algo_class

    def __getattr__(self, name: str) -> Any:
        return getattr(self.algo_class, name)

    def load(self, path: Any, *args: Any, **kwargs: Any) -> BaseAlgorithm:
        """
        ``algo_class.load`` with ``buffer_size=1`` unless given.

        :param path: the saved model
        :param args: passed on
        :param kwargs: passed on
        :return: the model
        """
        kwargs.setdefault("buffer_size", 1)
        return self.algo_class.load(path, *args, **kwargs)


@contextlib.contextmanager
def loading_for_inference() -> Iterator[None]:
    """
    Within this context, ``ALGOS[name].load`` of the algorithms we add does not allocate a replay buffer.

    :return: a context manager that restores the RL Zoo's ``ALGOS`` on exit
    """
    saved = {name: utils.ALGOS[name] for name in ZOO_ALGOS if name in utils.ALGOS}
    try:
        for name, algo_class in saved.items():
            utils.ALGOS[name] = _InferenceLoader(algo_class)  # type: ignore[assignment]
        yield
    finally:
        utils.ALGOS.update(saved)
