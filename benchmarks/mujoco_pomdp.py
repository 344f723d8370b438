"""
MVRL against SB3 TD3 and SAC on the partially observed MuJoCo tasks, run through the RL Zoo as a user would.

Each run is ``python train.py --algo ALGO --env ENV --seed SEED -n STEPS`` with the hyperparameters of
``hyperparams/ALGO.yml`` (TD3: the RL Zoo's MuJoCo settings; SAC: SB3 defaults with learning_starts 1e4;
MVRL: TD3's budget, noise, learning_starts and MLP, its own defaults otherwise), and the RL Zoo's evaluation:
deterministic, every ``--eval-freq`` steps, over 10 episodes on a separate env. Each run gets its own log
folder; its evaluations are appended to a JSON-lines file as it ends, and runs already there are skipped,
so the script can be stopped and started again. ``--jobs`` runs go at a time, each with ``--threads``
torch threads.

    python benchmarks/mujoco_pomdp.py --envs HalfCheetahNoVel-v5 --algos mvrl td3 sac --seeds 1 2 3 --steps 50000
"""

import argparse
import json
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from results_io import append_result

ROOT = Path(__file__).resolve().parent.parent


def run(algo: str, env: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    log_folder = args.log_folder / env / algo / f"seed{seed}"
    # A run stopped half-way left a folder behind: start it again from scratch
    shutil.rmtree(log_folder, ignore_errors=True)
    command = [
        sys.executable,
        str(ROOT / "train.py"),
        *("--algo", algo, "--env", env, "--seed", str(seed), "-n", str(args.steps)),
        *("--eval-freq", str(args.eval_freq), "--eval-episodes", "10", "--n-eval-envs", "1"),
        *("--num-threads", str(args.threads), "-f", str(log_folder), "--log-interval", "-1"),
    ]
    start = time.time()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    (evaluations_file,) = log_folder.glob(f"{algo}/{env}_*/evaluations.npz")
    evaluations = np.load(evaluations_file)
    returns = [float(np.mean(r)) for r in evaluations["results"]]
    return {
        "env": env,
        "algo": algo,
        "seed": seed,
        "steps": args.steps,
        "eval_steps": [int(t) for t in evaluations["timesteps"]],
        "evaluations": returns,
        "final": returns[-1],
        "last5": float(np.mean(returns[-5:])),
        "seconds": round(time.time() - start, 1),
        "threads": args.threads,
        "jobs": args.jobs,
    }


def summarise(rows: list[dict[str, Any]]) -> None:
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["env"], row["algo"]), []).append(row)
    for (env, algo), group in sorted(groups.items()):
        finals = [row["final"] for row in group]
        last5 = [row["last5"] for row in group]
        seeds = sorted(row["seed"] for row in group)
        print(
            f"{env} {algo} seeds {seeds}: final {np.mean(finals):.1f} ± {np.std(finals):.1f}, "
            f"mean of the last 5 evaluations {np.mean(last5):.1f} ± {np.std(last5):.1f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["HalfCheetahNoVel-v5"])
    parser.add_argument("--algos", nargs="+", default=["mvrl", "td3", "sac"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-freq", type=int, default=5_000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--log-folder", type=Path, default=ROOT / "logs" / "mujoco_pomdp")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "mujoco_pomdp.jsonl")
    args = parser.parse_args()
    rows = [json.loads(line) for line in args.out.read_text().splitlines()] if args.out.exists() else []
    done = {(row["env"], row["algo"], row["seed"], row["steps"]) for row in rows}
    # Seeds outermost, so that a stopped benchmark has every algorithm on the same seeds
    todo = [
        (algo, env, seed)
        for seed in args.seeds
        for env in args.envs
        for algo in args.algos
        if (env, algo, seed, args.steps) not in done
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()

    def run_and_record(algo: str, env: str, seed: int) -> None:
        row = run(algo, env, seed, args)
        with lock:
            rows.append(row)
            append_result(args.out, row)
        print(f"{env} {algo} seed {seed}: final {row['final']:.1f} in {row['seconds']:.0f} s", flush=True)

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for future in [pool.submit(run_and_record, *run_key) for run_key in todo]:
            future.result()
    summarise(rows)


if __name__ == "__main__":
    main()
