"""
The deprecated options, each with the measurement that decided it (docs/design.md, "Options: evidence and verdict"),
and their warning. A deprecated option keeps working exactly as before until the version that removes it, and a model
saved with it loads and acts as it did.
"""

import inspect
import os
import warnings
from collections.abc import Mapping
from typing import Any, NamedTuple

import stable_baselines3

# The next minor version after sb3_mvrl/version.py's: the one that removes the options below
REMOVED_IN = "0.2.0"
# The section of docs/design.md with the table of options, their evidence and verdicts
VERDICTS = "Options: evidence and verdict"
# The warning names the user's line, not ours or SB3's (a policy is built deep inside the algorithm's constructor)
_INTERNAL_DIRS = tuple(
    os.path.dirname(os.path.abspath(init)) + os.sep for init in (os.path.dirname(__file__), stable_baselines3.__file__)
)


class Deprecation(NamedTuple):
    """
    :param evidence: what the measurements showed, in one clause
    :param section: the section of docs/design.md that holds them
    """

    evidence: str
    section: str


DEPRECATED_OPTIONS: dict[str, Deprecation] = {
    "history_grad_steps": Deprecation(
        "it sped up the GRU that read one window step at a time (MVRL / TD3 throughput 0.612 against 0.556), and the "
        "chunked GRU of the default (history_chunk_size=5) does more (0.720); it learned level on PendulumNoVel-v1 "
        "(-160.7 against -165.1, seeds 1 to 3)",
        "Speed: where the time goes",
    ),
    "future_action": Deprecation(
        "it ended level with the action-free head on PendulumNoVel-v1 (-160 against -158, seeds 10 to 12)",
        "Tuning the method",
    ),
    "future_features": Deprecation(
        "False ended level on HalfCheetah-v5 (4626 against 4548, one seed)",
        "Tuning the method",
    ),
    "future_trains_present": Deprecation(
        "False cost 46% on HalfCheetahNoVel-v5 (2839 against 5262, one seed) and ended level on PendulumNoVel-v1; its "
        "gain on HalfCheetah-v5 (3881 against 2909, one seed) is within that task's seed spread and below the default's "
        "6045 on that seed",
        "Tuning the method",
    ),
    "history_gain": Deprecation(
        "0.1 made the heads at 1e-3 with the history encoder at 1e-4 learn on HalfCheetah-v5 (4548 against -594, one "
        "seed), but that configuration cost on HalfCheetahNoVel-v5 (3440 and 3087 against 3606 and 4993), and the "
        "default's input scale reached 6045 on the same seed",
        "Tuning the method",
    ),
    "history_symlog": Deprecation(
        "it raised HalfCheetah-v5 (4840 against 3737, seeds 100 and 101) but cost 13.8% on HalfCheetahNoVel-v5 (3712 "
        "against 4305, seeds 100 to 103), and the default's unit scale does better on HalfCheetah-v5 on both seeds "
        "(6045 and 4590 against 5399 and 4282)",
        "Tuning the method",
    ),
    "normalize_future": Deprecation(
        "it cost 44% on HalfCheetahNoVel-v5 (2965 against 5262, one seed); its gain on HalfCheetah-v5 (4581 against "
        "2909, one seed) is within that task's seed spread and below the default's 6045 on that seed",
        "Tuning the method",
    ),
    "future_symlog": Deprecation(
        "with history_symlog it did worse on HalfCheetah-v5 than history_symlog alone (2466 against 4840, seeds 100 and 101)",
        "Tuning the method",
    ),
    "batch_size_growth": Deprecation(
        "it was never run, and the clustering it acts with is off by default (13% lower on HalfCheetahNoVel-v5, seeds "
        "100 to 103)",
        "Clustering",
    ),
    "exploration_noise": Deprecation(
        "it duplicates action_noise, and makes action_noise=None mean Gaussian noise where SB3's TD3 adds none",
        VERDICTS,
    ),
}


def _user_stacklevel() -> int:
    """
    :return: the ``stacklevel`` of ``warnings.warn``, called from :func:`warn_deprecated`, that names the first frame
        outside sb3_mvrl and SB3
    """
    # Counted from this frame: stacklevel 1 names warn_deprecated, one frame back
    frame = inspect.currentframe()
    level = 0
    while frame is not None and frame.f_code.co_filename.startswith(_INTERNAL_DIRS):
        frame = frame.f_back
        level += 1
    return max(level, 1)


def warn_deprecated(option: str, value: Any, instead: str) -> None:
    """
    :param option: a key of :data:`DEPRECATED_OPTIONS`
    :param value: the value it was given
    :param instead: what to do instead, a sentence
    """
    deprecation = DEPRECATED_OPTIONS[option]
    where = f'"{deprecation.section}"' + ("" if deprecation.section == VERDICTS else f', verdict in "{VERDICTS}"')
    warnings.warn(
        f"{option}={value!r} is deprecated and will be removed in sb3_mvrl {REMOVED_IN}: {deprecation.evidence} "
        f"(docs/design.md, {where}). {instead}",
        DeprecationWarning,
        stacklevel=_user_stacklevel(),
    )


def warn_deprecated_options(values: Mapping[str, Any], defaults: Mapping[str, Any]) -> None:
    """
    Warn for each deprecated option that is not at its default: a model built or loaded with the defaults does not warn.

    :param values: options by name
    :param defaults: their defaults
    """
    for option, value in values.items():
        if option in DEPRECATED_OPTIONS and value != defaults[option]:
            warn_deprecated(
                option,
                value,
                f"Leave it at its default ({defaults[option]!r}); until then a model saved with it loads and acts as before.",
            )
