"""
Write the models that tests/test_saved_models.py loads to check the deprecated options: one small model per option,
trained and saved with that option set, and the actions it takes on make_saved_models.py's observations. Until the
option is removed, such a model must load with it and act exactly as it did.

    python tests/data/make_deprecated_models.py
"""

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from make_saved_models import POLICY, act

from sb3_mvrl import MVRL, MVSAC

DATA = Path(__file__).resolve().parent
ACTIONS = DATA / "deprecated_options_actions.npz"
# Each deprecated option: the algorithm that saved it (MVRL and MVSAC share the policy, so they take turns), whether it
# is a policy option, and the value it was saved with (clustering on for batch_size_growth, which acts only then)
MODELS: dict[str, tuple[type[MVRL] | type[MVSAC], bool, Any]] = {
    "history_grad_steps": (MVRL, True, 2),
    "future_action": (MVSAC, True, True),
    "future_features": (MVRL, True, False),
    "future_trains_present": (MVSAC, True, False),
    "history_gain": (MVRL, True, 0.1),
    "history_symlog": (MVSAC, True, True),
    "normalize_future": (MVRL, True, True),
    "future_symlog": (MVSAC, True, True),
    "batch_size_growth": (MVSAC, False, True),
    "exploration_noise": (MVRL, False, 0.3),
}


def path(option: str) -> Path:
    """
    :param option: a deprecated option
    :return: the file of the model saved with it
    """
    algo = MODELS[option][0]
    return DATA / f"{algo.__name__.lower()}_deprecated_{option}.zip"


def main() -> None:
    if ACTIONS.exists():
        raise SystemExit("The models exist: move them away first (tests/test_saved_models.py reads them).")
    th.set_num_threads(1)
    expected = {}
    for option, (algo, in_policy, value) in MODELS.items():
        kwargs: dict[str, Any] = {}
        if in_policy:
            kwargs["policy_kwargs"] = {**POLICY, option: value}
        else:
            kwargs.update(policy_kwargs=POLICY, **{option: value})
        if option == "batch_size_growth":
            kwargs.update(cluster_sample_ratio=0.15, cluster_freq=100)
        model = algo(
            "MlpMultiViewPolicy", "PendulumNoVel-v1", learning_starts=100, buffer_size=1_000, seed=0, device="cpu", **kwargs
        )
        model.learn(200)
        model.save(path(option))
        expected[option] = act(model)
    np.savez(ACTIONS, **expected)


if __name__ == "__main__":
    main()
