"""Checks of the settings that the algorithms, the replay buffer and the policy share, each written once."""


def check_history_length(history_length: int) -> None:
    """
    :param history_length: number of past (observation, action) pairs in a window
    :raises ValueError: when it is below 1
    """
    if history_length < 1:
        raise ValueError(f"history_length must be at least 1, got {history_length}.")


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
