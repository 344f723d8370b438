"""
The losses of MVRL's first gradient steps, one value per step, to compare two versions of the code on the same seed.

The run is ``hyperparams/mvrl.yml``'s PendulumNoVel-v1 entry (``learning_starts=10000``, ``gamma=0.98``), seed 1,
for ``--gradient-steps`` gradient steps after the exploration steps. ``--record`` writes the losses of whatever
``sb3_mvrl`` is imported (put an older checkout first on ``PYTHONPATH`` to record it); ``--compare`` reads two
records and prints the largest difference per loss, absolute and relative to the loss's mean magnitude:

    PYTHONPATH=/path/to/old/checkout python benchmarks/loss_curves.py --record old.json
    python benchmarks/loss_curves.py --record new.json
    python benchmarks/loss_curves.py --compare old.json new.json
"""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from results_io import commit, machine

LOSSES = ("critic_loss", "actor_loss", "future_loss")


def record(gradient_steps: int, threads: int) -> dict[str, Any]:
    """
    :param gradient_steps: gradient steps to record
    :param threads: torch threads
    :return: the losses of each gradient step (the actor's every ``policy_delay`` steps), and the commit that made them
    """
    import sb3_mvrl
    from sb3_mvrl import MVRL

    th.set_num_threads(threads)
    learning_starts = 10_000
    model = MVRL(
        "MlpMultiViewPolicy",
        "PendulumNoVel-v1",
        gamma=0.98,
        buffer_size=200_000,
        learning_starts=learning_starts,
        cluster_freq=3000,
        seed=1,
        device="cpu",
    )
    losses: dict[str, list[float]] = {name: [] for name in LOSSES}
    train = model.train

    def train_and_record(*args: Any, **kwargs: Any) -> None:
        # One gradient step per call (train_freq=1, gradient_steps=1): the logger holds that step's losses
        train(*args, **kwargs)
        for name in LOSSES:
            value = model.logger.name_to_value.get(f"train/{name}")
            if value is not None:
                losses[name].append(float(value))
                model.logger.name_to_value.pop(f"train/{name}")

    model.train = train_and_record  # type: ignore[method-assign]
    model.learn(learning_starts + gradient_steps)
    checkout = Path(sb3_mvrl.__file__).parent.parent
    return {"code": commit(checkout), "machine": machine(), "threads": threads, "losses": losses}


def compare(first: dict[str, Any], second: dict[str, Any]) -> dict[str, dict[str, float]]:
    """
    :param first: a record
    :param second: another record
    :return: per loss, the steps compared and the largest absolute and relative difference
    """
    result = {}
    for name in LOSSES:
        a, b = np.asarray(first["losses"][name]), np.asarray(second["losses"][name])
        n = min(len(a), len(b))
        difference = np.abs(a[:n] - b[:n])
        result[name] = {
            "steps": n,
            "max_abs_difference": float(difference.max(initial=0.0)),
            "max_relative_difference": float(difference.max(initial=0.0) / max(np.abs(a[:n]).mean(), 1e-12)),
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--record", type=Path, default=None, help="write the losses of the imported sb3_mvrl here")
    parser.add_argument("--compare", type=Path, nargs=2, default=None, help="two records to compare")
    parser.add_argument("--gradient-steps", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.record is not None:
        args.record.write_text(json.dumps(record(args.gradient_steps, args.threads)))
    if args.compare is not None:
        first, second = (json.loads(path.read_text()) for path in args.compare)
        print(json.dumps(compare(first, second), indent=2))


if __name__ == "__main__":
    main()
