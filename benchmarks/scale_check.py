"""
Where does a fixed input scale act? For each task and tuning seed, train MVRL through the RL Zoo's ``train.py``
(the benchmark's own path: same seeding, same hyperparameter files) just past ``learning_starts``, once with
the raw history input and once with a fixed unit scale (``history_scale_fixed``), and record the divisor that the
scale fitted on the exploration steps. Where every divisor is exactly 1, training with the scale is training without
it: the script checks that too, bit for bit, on every parameter after ``--updates`` gradient steps.

One JSON line per (task, seed) in ``benchmarks/results/scale_check.jsonl``:

    python benchmarks/scale_check.py --envs HalfCheetahNoVel-v5 --seeds 100 101 102 103
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from results_io import commit, machine
from run import DEFAULTS, FIXED_SCALE, ROOT, Job, file_entry, hyperparams_arguments, settings
from stable_baselines3.common.save_util import load_from_zip_file

RESULTS = Path(__file__).resolve().parent / "results" / "scale_check.jsonl"


def train(job: Job, folder: Path, threads: int) -> dict[str, th.Tensor]:
    """
    :param job: the job (its ``steps`` just past ``learning_starts``)
    :param folder: the RL Zoo log folder
    :param threads: torch threads
    :return: the trained policy's parameters and buffers, by name
    """
    command = [
        sys.executable,
        str(ROOT / "train.py"),
        *("--algo", job.algo, "--env", job.env, "--seed", str(job.seed), "-n", str(job.steps)),
        *("--eval-freq", "-1", "--num-threads", str(threads), "-f", str(folder), "--log-interval", "-1"),
        *hyperparams_arguments(job),
    ]
    completed = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    if completed.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{completed.stderr[-3000:]}")
    (model_file,) = folder.glob(f"{job.algo}/{job.env}_*/{job.env}.zip")
    _, params, _ = load_from_zip_file(model_file, device="cpu")
    return params["policy"]


def check(env: str, seed: int, updates: int, threads: int) -> dict[str, Any]:
    """
    :param env: the env id
    :param seed: the training seed
    :param updates: gradient steps after ``learning_starts`` (one per env step, as in the benchmark)
    :param threads: torch threads
    :return: the record: the fitted divisor per dimension and whether the two trainings ended bitwise alike
    """
    steps = int(file_entry("mvrl", env)["learning_starts"]) + updates
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        candidate = Job("mvrl", env, seed, steps, "fixed_scale", settings(DEFAULTS, policy_kwargs=FIXED_SCALE))
        scaled = train(candidate, Path(tmp, "scaled"), threads)
        raw = train(Job("mvrl", env, seed, steps, "raw", settings(DEFAULTS)), Path(tmp, "raw"), threads)
    mean, var = scaled["history_scale.mean"].double(), scaled["history_scale.var"].double()
    rms = (mean.square() + var).sqrt()
    divisor = (rms.clamp(min=FIXED_SCALE["history_scale_bound"]) / FIXED_SCALE["history_scale_bound"]).tolist()
    # The scale's statistics, which only the scaled policy has (once itself, once in each encoder that shares it)
    parameters = {name: value for name, value in scaled.items() if "history_scale." not in name}
    return {
        "env": env,
        "seed": seed,
        "steps": steps,
        "fitted_on": int(scaled["history_scale.count"].item()),
        "rms": [round(value, 4) for value in rms.tolist()],
        "divisor": [round(value, 4) for value in divisor],
        "identity": bool(np.all(np.array(divisor) == 1.0)),
        "same_parameters": parameters.keys() == raw.keys() and all(th.equal(parameters[k], raw[k]) for k in raw),
        "settings": FIXED_SCALE,
        "seconds": round(time.monotonic() - start, 1),
        "threads": threads,
        "commit": commit(),
        "machine": machine(),
    }


def summary(records: list[dict[str, Any]]) -> str:
    """
    :param records: the check's records
    :return: a markdown table, one row per task: the seeds, the dimensions that the scale divides and by how much,
        and whether the scaled training matched the raw one bit for bit
    """
    lines = [
        "| task | seeds | dimensions divided (of all) | divisors | the same parameters as raw, bit for bit |",
        "|---|---|---|---|---|",
    ]
    for env in dict.fromkeys(record["env"] for record in records):
        rows = [record for record in records if record["env"] == env]
        divisors = np.array([row["divisor"] for row in rows])
        acting = np.flatnonzero((divisors > 1.0).any(axis=0))
        spread = f"{divisors[:, acting].min():.2f} to {divisors[:, acting].max():.2f}" if acting.size else "1 (all)"
        same = "yes" if all(row["same_parameters"] for row in rows) else "no"
        if all(row["steps"] - row["fitted_on"] < 2 for row in rows):
            same = "(not checked: one update)"
        seeds = ", ".join(str(row["seed"]) for row in rows)
        lines.append(f"| {env} | {seeds} | {acting.tolist() or 'none'} (of {divisors.shape[1]}) | {spread} | {same} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--summary", action="store_true", help="print the results file as a markdown table and stop")
    parser.add_argument("--envs", nargs="+", help="env ids")
    # The check reads no return, so it chooses nothing: on the benchmark's seeds it only tells whether their runs change
    # under the scale (where every divisor is 1, they do not)
    parser.add_argument("--seeds", nargs="+", type=int, help="training seeds")
    parser.add_argument("--updates", type=int, default=200, help="gradient steps after learning_starts")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the JSON-lines file to append to")
    args = parser.parse_args()
    if args.summary:
        print(summary([json.loads(line) for line in args.out.read_text().splitlines()]))
        return
    if not args.envs or not args.seeds:
        parser.error("--envs and --seeds are needed to run the check")
    for env in args.envs:
        for seed in args.seeds:
            record = check(env, seed, args.updates, args.threads)
            with open(args.out, "a") as file:
                file.write(json.dumps(record) + "\n")
            print(env, seed, "divisor", record["divisor"], "identity", record["identity"], "same", record["same_parameters"])


if __name__ == "__main__":
    main()
