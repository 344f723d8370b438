"""Models saved by an earlier commit load with the settings they were trained with and act as they did (to float round-off)."""

import sys
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_mvrl import MVRL, MVSAC

DATA = Path(__file__).resolve().parent / "data"
sys.path.insert(0, str(DATA))
from make_saved_models import act  # noqa: E402


def saved_actions(name: str) -> np.ndarray:
    return np.load(DATA / "saved_models_actions.npz")[name]


@pytest.mark.parametrize("algo", [MVRL, MVSAC])
def test_a_model_saved_with_the_raw_history_input_keeps_it(algo):
    # Saved by tests/data/make_saved_models.py at the class defaults of the time: the GRU read the observations as they
    # were, and the file names no input-scaling setting; whatever the defaults become, the model must load that way
    path = DATA / f"{algo.__name__.lower()}_pendulum_novel.zip"
    data, _, _ = load_from_zip_file(path, load_data=True, device="cpu")
    assert not {"history_unit_scale", "history_scale_bound", "history_scale_fixed"} & set(data["policy_kwargs"])
    model = algo.load(path, device="cpu")
    assert model.policy.history_scale is None and not model.policy.history_unit_scale
    np.testing.assert_allclose(act(model), saved_actions(algo.__name__.lower()), rtol=0, atol=1e-6)
