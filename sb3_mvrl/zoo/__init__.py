"""
RL Zoo (rl-zoo3) integration: importing this module adds the algorithms ``mvrl``, ``mvsac`` and ``td3_history`` to the
RL Zoo, with their Optuna samplers, and makes sb3_mvrl's hyperparameter files the default (see ``docs/zoo.md``).

Command line: ``python -m sb3_mvrl.zoo train|enjoy|record_video|plot ...`` or, from a checkout,
``python train.py ...`` and ``python enjoy.py ...``.
"""

from sb3_mvrl.envs.registration import unregister_zoo_envs

# Before the RL Zoo is imported (below): it registers its own PendulumNoVel-v1 and would warn over ours
unregister_zoo_envs()

from sb3_mvrl.zoo.cli import enjoy, main, plot, record_video, train  # noqa: E402
from sb3_mvrl.zoo.hyperparams_opt import convert_mvrl_params, sample_mvrl_params  # noqa: E402
from sb3_mvrl.zoo.registration import (  # noqa: E402
    HYPERPARAMS_ENV_VAR,
    ZOO_ALGOS,
    default_config,
    hyperparams_folder,
    loading_for_inference,
    register,
)

register()

__all__ = [
    "HYPERPARAMS_ENV_VAR",
    "ZOO_ALGOS",
    "convert_mvrl_params",
    "default_config",
    "enjoy",
    "hyperparams_folder",
    "loading_for_inference",
    "main",
    "plot",
    "record_video",
    "register",
    "sample_mvrl_params",
    "train",
]
