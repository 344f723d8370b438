"""
Cost of one clustering of MVRL's replay buffer (embedding every stored transition, multi-view k-means, labels),
against the wall time of the ``cluster_freq`` training steps between two clusterings.

The buffer is filled with synthetic transitions of the env's shapes (random observations and actions,
episodes of 1000 steps), written straight into its arrays, so a 1e6-transition buffer is ready in seconds.
Training time per step is measured on the same model for ``--train-steps`` steps.

    python benchmarks/buffer_clustering.py --env HalfCheetah-v5 --sizes 100000 1000000 --threads 2
"""

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch as th
from results_io import append_result, commit, machine

from sb3_mvrl import MVRL


def fill(model: MVRL, size: int, seed: int = 0) -> None:
    buffer = model.replay_buffer
    rng = np.random.default_rng(seed)
    obs_shape = buffer.observations.shape[2:]
    buffer.observations[:size] = rng.normal(size=(size, 1, *obs_shape))
    buffer.next_observations[:size] = rng.normal(size=(size, 1, *obs_shape))
    buffer.actions[:size] = rng.uniform(-1, 1, size=buffer.actions[:size].shape)
    buffer.rewards[:size] = rng.normal(size=(size, 1))
    buffer.episode_steps[:size] = (np.arange(size) % 1000)[:, None]
    buffer.pos, buffer.full = size % buffer.buffer_size, size == buffer.buffer_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--train-steps", type=int, default=1_000)
    parser.add_argument("--cluster-freq", type=int, nargs="+", default=[100_000], help="schedules to report the share for")
    parser.add_argument("--out", type=Path, default=None, help="append the results as JSON lines")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    for size in args.sizes:
        model = MVRL(
            "MlpMultiViewPolicy",
            args.env,
            buffer_size=size,
            learning_starts=0,
            policy_kwargs=dict(net_arch=[400, 300]),
            seed=0,
            device="cpu",
        )
        fill(model, size)
        model.learn(100)  # sets up the logger and warms up
        start = time.perf_counter()
        model.learn(args.train_steps, reset_num_timesteps=False)
        train_seconds_per_step = (time.perf_counter() - start) / args.train_steps
        start = time.perf_counter()
        model.cluster_replay_buffer()
        cluster_seconds = time.perf_counter() - start
        sizes = np.bincount(model.replay_buffer.labels[model.replay_buffer.labels >= 0], minlength=model.n_clusters)
        result = {
            "env": args.env,
            "transitions": size,
            "threads": args.threads,
            "machine": machine(),
            "cluster_seconds": round(cluster_seconds, 2),
            "train_seconds_per_step": round(train_seconds_per_step, 4),
            # The share of wall time one clustering takes, every cluster_freq training steps
            "cluster_share_of_wall_time": {
                str(freq): round(cluster_seconds / (cluster_seconds + freq * train_seconds_per_step), 4)
                for freq in args.cluster_freq
            },
            "commit": commit(),
            # Other work on the machine (two training runs read about 2 on 2 cores): timings quoted only near 1
            "load_average_1min": round(os.getloadavg()[0], 2),
            "cluster_sizes": sizes.tolist(),
        }
        print(json.dumps(result), flush=True)
        if args.out is not None:
            append_result(args.out, result)


if __name__ == "__main__":
    main()
