"""
A fingerprint of training: the SHA-256 of every parameter and buffer of MVRL's and MVSAC's policies after a few hundred
gradient steps on a partially observed task, one torch thread. Two checkouts that print the same fingerprints train
bit for bit alike, so a change that prints the same leaves the runs started before it valid.

    python benchmarks/fingerprint.py                 # this checkout
    python benchmarks/fingerprint.py --steps 1500 --env HopperNoVel-v5
"""

import argparse
import hashlib

import torch as th

import sb3_mvrl  # noqa: F401  (registers the partially observed task ids)
from sb3_mvrl import MVRL, MVSAC


def fingerprint(algo_class: type[MVRL] | type[MVSAC], env_id: str, steps: int, seed: int = 1) -> str:
    """
    :param algo_class: MVRL or MVSAC
    :param env_id: the env
    :param steps: training steps (updates start after 300, so ``steps - 300`` gradient steps)
    :param seed: the seed
    :return: the hexadecimal SHA-256 of the policy's state dict, tensor by tensor in name order
    """
    model = algo_class("MlpMultiViewPolicy", env_id, learning_starts=300, seed=seed, policy_kwargs={"net_arch": [64, 64]})
    model.learn(steps)
    digest = hashlib.sha256()
    for name, tensor in sorted(model.policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetahNoVel-v5")
    parser.add_argument("--steps", type=int, default=800)
    args = parser.parse_args()
    th.set_num_threads(1)
    for algo_class in (MVRL, MVSAC):
        print(f"{algo_class.__name__} {args.env} {args.steps} steps: {fingerprint(algo_class, args.env, args.steps)}")


if __name__ == "__main__":
    main()
