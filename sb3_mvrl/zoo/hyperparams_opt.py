"""Optuna sampler of MVRL and MVSAC hyperparameters for the RL Zoo's ``-optimize``."""

import os
import socket
from typing import Any

import optuna
from rl_zoo3.hyperparams_opt import convert_offpolicy_params

from sb3_mvrl.mvrl.policies import VIEWS

# Names of the RL Zoo's off-policy net sizes (small [64, 64], medium [256, 256], big [400, 300])
NET_ARCH_NAMES = ["small", "medium", "big"]
# Trials stored before the deprecated options left the search space hold two categoricals:
# - "history_input", what the history GRU read: the observations as they are, through symlog (history_symlog), or
#   each dimension divided by max(1, RMS / 2), fitted after exploration (history_unit_scale at its defaults; a trial
#   stored before the policy defaults' version 1, docs/changelog.md, ran it with the running RMS and a bound of 1).
#   Trials sampled since hold the bool "history_unit_scale": a categorical's choices cannot change within a study,
#   so a shared one goes on under a new name;
# - "future_targets", the future head's targets: as they are, standardised per dimension (normalize_future), symlog
#   of the next observation (future_symlog).
# Each categorical: the bool param that trials stored before it held, the choice that bool meant, and the policy
# kwarg that each choice other than "raw" turns on
CHOICES: dict[str, tuple[str, str, dict[str, str]]] = {
    "history_input": ("history_symlog", "symlog", {"symlog": "history_symlog", "unit_scale": "history_unit_scale"}),
    "future_targets": ("normalize_future", "standardised", {"standardised": "normalize_future", "symlog": "future_symlog"}),
}


def worker_name() -> str:
    """
    :return: ``host:pid`` of this process, recorded on each trial so that the trials of a study shared by
        several workers (or machines) can be told apart
    """
    return f"{socket.gethostname()}:{os.getpid()}"


def convert_mvrl_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn the values an Optuna trial holds into MVRL keyword arguments.

    Used on freshly sampled values and, by the RL Zoo's ``--trial-id``, on the params of a stored trial.

    :param sampled_params: the trial's params (``one_minus_gamma``, ``batch_size_pow``, ``net_arch`` name, ...)
    :return: keyword arguments for ``MVRL`` or ``MVSAC``
    """
    hyperparams = dict(sampled_params)
    names = (
        "history_hidden_size",
        "history_chunk_size",
        "future_action",
        "future_features",
        "future_trains_present",
    )
    history_kwargs = {name: hyperparams.pop(name) for name in names if name in hyperparams}
    if "history_unit_scale" in hyperparams:
        # Sampled as it is now: the raw observations or the unit scale
        history_kwargs["history_unit_scale"] = hyperparams.pop("history_unit_scale")
    elif "history_input" not in hyperparams and "history_symlog" not in hyperparams:
        # A trial stored before the GRU's input was sampled at all ran on the raw observations, the default of then
        hyperparams["history_input"] = "raw"
    for name, (stored_before, stored_true, flags) in CHOICES.items():
        if stored_before in hyperparams:
            # A trial stored before the choice became one categorical holds a bool
            hyperparams[name] = stored_true if hyperparams.pop(stored_before) else "raw"
        if name in hyperparams:
            choice = hyperparams.pop(name)
            history_kwargs.update({kwarg: choice == value for value, kwarg in flags.items()})
    # Clustering on is the sampled cluster_sample_ratio; off leaves MVRL's default (0)
    hyperparams.pop("clustering", None)
    if "future_head" in hyperparams:
        future_head = hyperparams.pop("future_head")
        history_kwargs["views"] = VIEWS if future_head else tuple(view for view in VIEWS if view != "future")
    # gamma, batch size and net_arch names as for the RL Zoo's own off-policy algorithms
    hyperparams = convert_offpolicy_params(hyperparams)
    hyperparams["policy_kwargs"].update(history_kwargs)
    return hyperparams


def sample_mvrl_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for MVRL and MVSAC hyperparams, with the signature of the RL Zoo's samplers: the multi-view settings
    and the ones that both algorithms share (neither samples anything of its own update).

    The sampled ``policy_kwargs`` replace those of the hyperparameter file, as for the RL Zoo's own algorithms.
    Deprecated options (docs/guide.md) are not searched; ``convert_mvrl_params`` still reads the trials of a study
    that sampled them. Clustering is off in about half of the trials, as by default; ``cluster_freq`` is the file's
    (a tenth of the file's ``n_timesteps``), not a share of the run's ``-n``.

    :param trial: the Optuna trial
    :param n_actions: size of the action space (unused: MVRL builds its own exploration noise)
    :param n_envs: number of envs (unused)
    :param additional_args: RL Zoo extras (HER settings, unused)
    :return: keyword arguments for ``MVRL``
    """
    sampled: dict[str, Any] = {
        "history_length": trial.suggest_categorical("history_length", [5, 10, 15, 20, 30]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 2e-3, log=True),
        # The history encoder's own rate (RESeL: a recurrent encoder often needs a smaller one than the heads)
        "history_learning_rate": trial.suggest_float("history_learning_rate", 1e-5, 2e-3, log=True),
        # From 2**6=64 to 2**9=512
        "batch_size_pow": trial.suggest_int("batch_size_pow", 6, 9),
        "tau": trial.suggest_float("tau", 0.001, 0.08, log=True),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "net_arch": trial.suggest_categorical("net_arch", NET_ARCH_NAMES),
        "history_hidden_size": trial.suggest_categorical("history_hidden_size", [32, 64, 128, 256]),
        # Window steps per GRU step; every sampled history_length is at least 5
        "history_chunk_size": trial.suggest_categorical("history_chunk_size", [1, 3, 5]),
        # How the GRU reads the observations: as they are, or through the unit scale (large ones saturate its gates)
        "history_unit_scale": trial.suggest_categorical("history_unit_scale", [False, True]),
        # Whether the policy has the future head at all
        "future_head": trial.suggest_categorical("future_head", [False, True]),
    }
    if sampled["future_head"]:
        # The weight of its auxiliary loss (its other options are deprecated)
        sampled["future_coef"] = trial.suggest_float("future_coef", 0.01, 10.0, log=True)
    # Clustering off (the default) or on, with the share of cluster-balanced samples around the paper's 0.15
    if trial.suggest_categorical("clustering", [False, True]):
        sampled["cluster_sample_ratio"] = trial.suggest_float("cluster_sample_ratio", 0.05, 0.5, log=True)

    trial.set_user_attr("gamma", 1 - sampled["one_minus_gamma"])
    trial.set_user_attr("batch_size", 2 ** sampled["batch_size_pow"])
    trial.set_user_attr("worker", worker_name())
    return convert_mvrl_params(sampled)
