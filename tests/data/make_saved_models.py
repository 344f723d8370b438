"""
Write the models that tests/test_saved_models.py loads: MVRL and MVSAC as this commit's code saves them with their
class defaults, and the actions they take on a fixed sequence of observations. A model saved today must load and
act the same way after any later change of a default.

    python tests/data/make_saved_models.py
"""

from pathlib import Path

import numpy as np
import torch as th

from sb3_mvrl import MVRL, MVSAC

DATA = Path(__file__).resolve().parent
POLICY = dict(net_arch=[16], history_hidden_size=8, present_dim=8, future_dim=8)


def observations() -> np.ndarray:
    """(20, 3) observations of PendulumNoVel-v1's shape, some beyond its unit-scale range, the same every time."""
    return np.random.default_rng(0).normal(scale=3.0, size=(20, 3)).astype(np.float32)


def act(model: MVRL | MVSAC) -> np.ndarray:
    """
    :param model: a model
    :return: (20, action_dim) its deterministic actions on :func:`observations`, one episode with its windows
    """
    state, actions = None, []
    for observation in observations():
        action, state = model.predict(observation[None], state=state, deterministic=True)
        actions.append(action[0])
    return np.array(actions)


def main() -> None:
    # The files stand for the defaults of the commit that wrote them: a new default needs new files beside them
    if (DATA / "saved_models_actions.npz").exists():
        raise SystemExit("The saved models exist: move them away first (tests/test_saved_models.py reads them).")
    th.set_num_threads(1)
    expected = {}
    for algo in (MVRL, MVSAC):
        model = algo(
            "MlpMultiViewPolicy",
            "PendulumNoVel-v1",
            learning_starts=100,
            buffer_size=1_000,
            policy_kwargs=POLICY,
            seed=0,
            device="cpu",
        )
        model.learn(200)
        name = algo.__name__.lower()
        model.save(DATA / f"{name}_pendulum_novel")
        expected[name] = act(model)
    np.savez(DATA / "saved_models_actions.npz", **expected)


if __name__ == "__main__":
    main()
