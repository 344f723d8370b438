"""
Training throughput and replay memory of MVRL against SB3 TD3 (and with ``--sac`` of MVSAC against SB3 SAC), measured
side by side in one process.

Both use the same MLP sizes and batch size on the same env. After a warm-up past ``learning_starts``, the
two models train in alternating chunks of ``--chunk`` steps, so that load from other processes on the
machine hits both alike; the figure is the median over chunks of seconds per 1,000 training steps (one env
step and one gradient step each; with ``--n-envs N``, 1,000 transitions, which take 1000 / N gradient steps).

    python benchmarks/throughput.py --env HalfCheetah-v5 --threads 1
    python benchmarks/throughput.py --env HalfCheetah-v5 --threads 1 --n-envs 4
    python benchmarks/throughput.py --env HalfCheetah-v5 --threads 1 --sac
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from results_io import append_result, commit, machine
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_mvrl import MVRL, MVSAC


def buffer_bytes_per_transition(model: BaseAlgorithm) -> float:
    buffer = model.replay_buffer
    assert buffer is not None
    total = sum(array.nbytes for array in vars(buffer).values() if isinstance(array, np.ndarray))
    return total / (buffer.buffer_size * buffer.n_envs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--chunk", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[400, 300])
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--n-envs", type=int, default=1, help="envs stepped together (one gradient step per env step)")
    parser.add_argument("--sac", action="store_true", help="also MVSAC against SB3 SAC (the same nets, batch and env)")
    parser.add_argument(
        "--mvrl-kwargs", type=json.loads, default={}, help="JSON, for MVRL and MVSAC, e.g. '{\"history_length\": 8}'"
    )
    parser.add_argument(
        "--finite-check",
        action="store_true",
        help="also MVRL with allow_non_finite=True (no check of each transition), and the check's own time per env step",
    )
    parser.add_argument("--out", type=Path, default=None, help="append the result as a JSON line")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    common: dict[str, Any] = dict(
        buffer_size=100_000, learning_starts=1_000, batch_size=args.batch_size, seed=0, device="cpu", verbose=0
    )

    def env() -> VecEnv:
        # One env per model: models that stepped one env in turn would each act on the other's last observation
        return make_vec_env(args.env, n_envs=args.n_envs, seed=0)

    mvrl_kwargs = dict(args.mvrl_kwargs)
    policy_kwargs = {"net_arch": args.net_arch, **mvrl_kwargs.pop("policy_kwargs", {})}
    models = {
        "td3": TD3("MlpPolicy", env(), policy_kwargs=dict(net_arch=args.net_arch), **common),
        # TD3 with the multi-tensor Adam that MVRL uses by default, to separate that gain from the rest
        "td3_foreach": TD3(
            "MlpPolicy", env(), policy_kwargs=dict(net_arch=args.net_arch, optimizer_kwargs={"foreach": True}), **common
        ),
        "mvrl": MVRL("MlpMultiViewPolicy", env(), policy_kwargs=policy_kwargs, **common, **mvrl_kwargs),
    }
    if args.sac:
        models["sac"] = SAC("MlpPolicy", env(), policy_kwargs=dict(net_arch=args.net_arch), **common)
        models["mvsac"] = MVSAC("MlpMultiViewPolicy", env(), policy_kwargs=policy_kwargs, **common, **mvrl_kwargs)
    if args.finite_check:
        models["mvrl_unchecked"] = MVRL(
            "MlpMultiViewPolicy", env(), policy_kwargs=policy_kwargs, allow_non_finite=True, **common, **mvrl_kwargs
        )
    for model in models.values():
        model.learn(common["learning_starts"] + 200)
    seconds: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(args.chunk, reset_num_timesteps=False)
            seconds[name].append((time.perf_counter() - start) * 1000 / args.chunk)
    result = {
        "env": args.env,
        "threads": args.threads,
        "n_envs": args.n_envs,
        "net_arch": args.net_arch,
        "batch_size": args.batch_size,
        "mvrl_kwargs": args.mvrl_kwargs,
        "machine": machine(),
        "code": commit(),
        "s_per_1000_steps": {name: round(float(np.median(values)), 2) for name, values in seconds.items()},
        "all_chunks": {name: [round(v, 2) for v in values] for name, values in seconds.items()},
        "bytes_per_transition": {name: buffer_bytes_per_transition(model) for name, model in models.items()},
    }
    if args.finite_check:
        # The check alone, on a transition of the env as the training loop passes it
        model = models["mvrl"]
        vec_env = model.get_env()
        assert vec_env is not None
        action = np.stack([model.action_space.sample() for _ in range(args.n_envs)])
        new_obs, reward, _, infos = vec_env.step(action)
        calls = 10_000
        start = time.perf_counter()
        for _ in range(calls):
            model._check_finite_transition(model.policy.scale_action(action), new_obs, reward, infos)
        result["finite_check_us_per_env_step"] = round((time.perf_counter() - start) * 1e6 / calls, 2)
    pairs = [("mvrl", "td3"), ("mvrl", "td3_foreach"), *([("mvsac", "sac")] if args.sac else [])]
    pairs += [("mvrl", "mvrl_unchecked")] if args.finite_check else []
    for name, reference in pairs:
        ratio = result["s_per_1000_steps"][reference] / result["s_per_1000_steps"][name]
        result[f"throughput_ratio_{name}_over_{reference}"] = round(ratio, 3)
    print(json.dumps(result, indent=2))
    if args.out is not None:
        append_result(args.out, result)


if __name__ == "__main__":
    main()
