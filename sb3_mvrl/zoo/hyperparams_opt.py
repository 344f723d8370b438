"""Optuna sampler of MVRL and MVSAC hyperparameters for the RL Zoo's ``-optimize``."""

import os
import socket
from typing import Any

import optuna
from rl_zoo3.hyperparams_opt import convert_offpolicy_params

from sb3_mvrl.mvrl.policies import VIEWS

# Names of the RL Zoo's off-policy net sizes (small [64, 64], medium [256, 256], big [400, 300])
NET_ARCH_NAMES = ["small", "medium", "big"]
# The future head's targets: as they are, standardised per dimension (normalize_future), symlog of the next
# observation (future_symlog)
FUTURE_TARGETS = ("raw", "standardised", "symlog")
# What the history GRU reads: the observations as they are, through symlog (history_symlog), or each dimension
# divided by max(1, RMS / 2), fitted after exploration (history_unit_scale at its defaults, the class default). A
# trial stored before the policy defaults' version 1 (docs/changelog.md) ran "unit_scale" with the running RMS
# and a bound of 1; the choices stay as they were, so that a shared study goes on
HISTORY_INPUTS = ("raw", "symlog", "unit_scale")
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
    if "history_input" not in hyperparams and "history_symlog" not in hyperparams:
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
    Clustering is off in about half of the trials, as by default; ``cluster_freq`` is the file's, which is a
    tenth of the file's ``n_timesteps``.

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
        # How the GRU reads the observations (large ones saturate its gates when read as they are)
        "history_input": trial.suggest_categorical("history_input", list(HISTORY_INPUTS)),
        # Whether the policy has the future head at all
        "future_head": trial.suggest_categorical("future_head", [False, True]),
    }
    if sampled["future_head"]:
        # Weight of its auxiliary loss, whether it sits in the critic and sees the action, whether its
        # prediction is an input of the heads or an auxiliary loss only, whether its loss trains the present MLP,
        # and its targets
        sampled["future_coef"] = trial.suggest_float("future_coef", 0.01, 10.0, log=True)
        sampled["future_action"] = trial.suggest_categorical("future_action", [False, True])
        sampled["future_features"] = trial.suggest_categorical("future_features", [False, True])
        sampled["future_trains_present"] = trial.suggest_categorical("future_trains_present", [False, True])
        sampled["future_targets"] = trial.suggest_categorical("future_targets", list(FUTURE_TARGETS))
    # Clustering off (the default) or on, with the share of cluster-balanced samples around the paper's 0.15
    if trial.suggest_categorical("clustering", [False, True]):
        sampled["cluster_sample_ratio"] = trial.suggest_float("cluster_sample_ratio", 0.05, 0.5, log=True)

    trial.set_user_attr("gamma", 1 - sampled["one_minus_gamma"])
    trial.set_user_attr("batch_size", 2 ** sampled["batch_size_pow"])
    trial.set_user_attr("worker", worker_name())
    return convert_mvrl_params(sampled)
