"""
History-view learning check: MVRL on PendulumNoVel-v1 (rl-zoo3's Pendulum with the velocity zeroed).

Settings: 30k steps, gamma 0.98, learning_starts 1e4, every other setting MVRL's default unless a named
variant overrides it; deterministic evaluation every 5k steps over 10 episodes on a separate env. The
baselines (``td3``, ``sac``, ``td3_history``) use rl-zoo3's Pendulum settings (lr 1e-3, net [400, 300],
buffer 2e5, normal action noise 0.1 for TD3) with the same budget, seeds and evaluation. Results are
appended to a JSON-lines file as each run ends, and runs already there are skipped, so the script can be
stopped and started again.

    python benchmarks/pendulum_novel.py --variants default --seeds 1 2 3 --threads 1
"""

import argparse
import copy
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import rl_zoo3.import_envs  # noqa: F401  (registers PendulumNoVel-v1)
import torch as th
from results_io import append_result
from rl_zoo3.wrappers import HistoryWrapper
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from sb3_mvrl import MVRL

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "separate_encoders": {"policy_kwargs": {"share_features_extractor": False}},
    "lr_1e-3": {"learning_rate": 1e-3},
    "no_future": {"policy_kwargs": {"views": ("history", "present")}},
    "no_history": {"policy_kwargs": {"views": ("present", "future")}},
    "history_only": {"policy_kwargs": {"views": ("history",)}},
    # One window step per GRU step: the default before history_chunk_size existed
    "chunk_1": {"policy_kwargs": {"history_chunk_size": 1}},
    "chunk_1_truncated_bptt_4": {"policy_kwargs": {"history_chunk_size": 1, "history_grad_steps": 4}},
    "chunk_3": {"policy_kwargs": {"history_chunk_size": 3}},
}
ZOO_PENDULUM: dict[str, Any] = {"learning_rate": 1e-3, "buffer_size": 200_000, "policy_kwargs": {"net_arch": [400, 300]}}
BASELINES: dict[str, tuple[type, dict[str, Any]]] = {
    "td3": (TD3, {**ZOO_PENDULUM, "action_noise": NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))}),
    "sac": (SAC, ZOO_PENDULUM),
    "td3_history": (TD3, {**ZOO_PENDULUM, "action_noise": NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))}),
}


def run(variant: str, seed: int, steps: int, eval_freq: int) -> dict[str, Any]:
    # The frame-stack baseline sees the last 15 observations and actions, as rl-zoo3's HistoryWrapper gives them
    wrapper = (lambda env: HistoryWrapper(env, horizon=15)) if variant == "td3_history" else None
    env = make_vec_env("PendulumNoVel-v1", n_envs=1, seed=seed, wrapper_class=wrapper)
    # Evaluation episodes use their own seeds, never the training env's
    eval_env = make_vec_env("PendulumNoVel-v1", n_envs=1, seed=10_000 + seed, wrapper_class=wrapper)
    if variant in BASELINES:
        algo, overrides = BASELINES[variant]
        # A copy: SB3 writes into policy_kwargs (SAC adds use_sde), which would leak into the next baseline
        model = algo("MlpPolicy", env, seed=seed, gamma=0.98, learning_starts=10_000, **copy.deepcopy(overrides))
    else:
        kwargs: dict[str, Any] = {"gamma": 0.98, "learning_starts": 10_000, **copy.deepcopy(VARIANTS[variant])}
        model = MVRL("MlpMultiViewPolicy", env, seed=seed, **kwargs)
    start = time.time()
    with tempfile.TemporaryDirectory() as log_path:
        # EvalCallback keeps its results only when it has a log path
        eval_callback = EvalCallback(eval_env, eval_freq=eval_freq, n_eval_episodes=10, log_path=log_path, verbose=1)
        model.learn(steps, callback=eval_callback)
    returns = [float(np.mean(r)) for r in eval_callback.evaluations_results]
    return {
        "variant": variant,
        "seed": seed,
        "steps": steps,
        "final": returns[-1],
        "last5": float(np.mean(returns[-5:])),
        "evaluations": returns,
        "seconds": round(time.time() - start, 1),
        "threads": th.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", nargs="+", default=["default"], choices=sorted([*VARIANTS, *BASELINES]))
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--eval-freq", type=int, default=5_000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "pendulum_novel.jsonl")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    done = {}
    if args.out.exists():
        done = {(r["variant"], r["seed"], r["steps"]): r for r in map(json.loads, args.out.read_text().splitlines())}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for variant in args.variants:
        for seed in args.seeds:
            key = (variant, seed, args.steps)
            if key in done:
                print(f"{variant}, seed {seed}: final {done[key]['final']:.1f} (already in {args.out})")
                continue
            result = run(variant, seed, args.steps, args.eval_freq)
            print(f"{variant}, seed {seed}: final {result['final']:.1f}, evaluations {result['evaluations']}", flush=True)
            append_result(args.out, result)


if __name__ == "__main__":
    main()
