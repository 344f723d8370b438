"""
The versions of the policy options' defaults. When a default changes, a model or a policy saved before loads with the
value it was trained with, not today's: each change is recorded here with the values of before.
"""

from typing import Any

# Each change of a policy option's default: the version that made it and the values the options had before. A model
# saved at an earlier version (0: before versions were recorded) names only the options its user passed, so it is
# rebuilt with the values it was trained with, not today's defaults
POLICY_DEFAULT_CHANGES: tuple[tuple[int, dict[str, Any]], ...] = (
    # The history GRU reads its window at unit scale, fitted after exploration with a bound of 2 (docs/design.md, "One
    # input scaling for every task"); before, the raw observations, and a unit scale that ran with a bound of 1
    (1, {"history_unit_scale": False, "history_scale_bound": 1.0, "history_scale_fixed": False}),
)
POLICY_DEFAULTS_VERSION = max((version for version, _ in POLICY_DEFAULT_CHANGES), default=0)


def policy_defaults_before(version: int) -> dict[str, Any]:
    """
    :param version: the defaults' version that a model was saved at
    :return: the policy options whose default has changed since, with the value each had at that version
    """
    values: dict[str, Any] = {}
    # The oldest change after the version holds the value of then
    for changed_in, before in sorted(POLICY_DEFAULT_CHANGES, key=lambda change: change[0], reverse=True):
        if changed_in > version:
            values.update(before)
    return values
