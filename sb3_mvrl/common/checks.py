"""Checks of the settings that the algorithms, the replay buffer and the policy share, each written once."""

from typing import Any

import numpy as np


class UnsupportedSpaceError(ValueError, AssertionError):
    """
    An observation or action space that the multi-view policies do not take. SB3's algorithms assert their spaces, so
    code written for them catches an ``AssertionError``: this is one, and a ``ValueError`` too (it still fires under
    ``python -O``, which drops asserts).
    """


def check_positive_int(**values: Any) -> None:
    """
    A size: an int (numpy's too), not a bool, and at least 1. A float such as 2.5 would otherwise pass the comparison
    and fail later, inside numpy or torch, with an error that does not name the setting.

    :param values: settings by name
    :raises ValueError: naming the first that is not a positive int
    """
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be at least 1 (an int), got {value!r}: pass a positive int.")


def check_history_length(history_length: int) -> None:
    """
    :param history_length: number of past (observation, action) pairs in a window
    :raises ValueError: when it is not an int of at least 1
    """
    check_positive_int(history_length=history_length)


def check_cluster_sample_ratio(cluster_sample_ratio: float) -> None:
    """
    :param cluster_sample_ratio: share of each batch drawn evenly across clusters
    :raises ValueError: when it is outside [0, 1]
    """
    if not 0.0 <= cluster_sample_ratio <= 1.0:
        raise ValueError(f"cluster_sample_ratio must be in [0, 1] (0 turns clustering off), got {cluster_sample_ratio}.")


def check_optimize_memory_usage(optimize_memory_usage: bool) -> None:
    """
    The multi-view replay buffer keeps a single observation array only with the next observations stored apart: with
    SB3's memory option the terminal observation of an episode would be overwritten by the first one of the next.

    :param optimize_memory_usage: SB3's memory option
    :raises ValueError: when it is True
    """
    if optimize_memory_usage:
        raise ValueError(
            "optimize_memory_usage=True is not supported: the terminal observation of an episode would be overwritten "
            "by the first observation of the next one, and the replay buffer already stores each transition once, "
            "whatever the history length. Pass optimize_memory_usage=False."
        )


def check_non_negative(**values: float) -> None:
    """
    :param values: settings by name, each of which 0 turns off
    :raises ValueError: naming the first negative one
    """
    for name, value in values.items():
        if value < 0:
            raise ValueError(f"{name} must be non-negative (0 turns it off), got {value}: pass {name}>=0.")


def check_use_sde(use_sde: bool, name: str, exploration: str) -> None:
    """
    SB3's ``SAC`` writes ``use_sde`` into the ``policy_kwargs`` dict it is given, so a dict shared with it reaches the
    multi-view policies with ``use_sde=False``: accepted, and ``True`` refused.

    :param use_sde: SB3's gSDE setting
    :param name: what refuses it (the algorithm or the policy class)
    :param exploration: how its actor explores instead
    :raises ValueError: when it is True
    """
    if use_sde:
        raise ValueError(f"{name} does not support gSDE (use_sde=True): {exploration}. Pass use_sde=False.")


def check_net_arch(net_arch: Any) -> tuple[list[int], list[int]]:
    """
    SB3's ``net_arch`` of an off-policy actor-critic, as ``get_actor_critic_arch`` reads it, with an error that names
    the fix where that one indexes a missing key or asserts (and ``python -O`` drops the assert).

    :param net_arch: one list of hidden layer widths for the actor and the critic, or ``dict(pi=[...], qf=[...])``
    :return: the actor's and the critic's hidden layer widths
    :raises ValueError: when it is neither, or a width is not a positive int
    """
    if isinstance(net_arch, list):
        actor_arch, critic_arch = net_arch, net_arch
    elif isinstance(net_arch, dict) and {"pi", "qf"} <= set(net_arch):
        actor_arch, critic_arch = net_arch["pi"], net_arch["qf"]
    else:
        raise ValueError(
            f"net_arch must be a list of hidden layer widths, shared by the actor and the critic, or a dict with the keys "
            f"'pi' (actor) and 'qf' (critic), got {net_arch!r}: e.g. net_arch=[256, 256] or "
            "net_arch=dict(pi=[256, 256], qf=[400, 300])."
        )
    for name, arch in (("pi", actor_arch), ("qf", critic_arch)):
        if not isinstance(arch, list):
            raise ValueError(f"net_arch's {name!r} must be a list of hidden layer widths, got {arch!r}.")
        for width in arch:
            check_positive_int(**{f"each width in net_arch's {name!r}": width})
    return actor_arch, critic_arch
