"""
Run a benchmark suite: every (algorithm, env, seed) job of the suite through the RL Zoo's ``train.py``, with the
hyperparameters of ``hyperparams/ALGO.yml`` and the RL Zoo's evaluation (deterministic, every 5k steps, 10
episodes on a separate env).

Each finished job leaves its ``evaluations.npz``, ``config.yml`` and a ``run.json`` (commit, machine, threads,
wall time, final and last-5 returns) in ``benchmarks/results/<algo>/<env_id>_<seed>/`` (a suite with variants,
such as ``tuning``, in ``benchmarks/results/<suite>/<variant>/<env_id>_<seed>/``). A job whose ``run.json``
exists is skipped, so a suite can be run over several sittings; ``--dry-run`` lists the jobs and what is done.

    python benchmarks/run.py quick --jobs 2
    python benchmarks/run.py tuning --only pendulum_ --dry-run
"""

import argparse
import ast
import json
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from results_io import machine

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"
MUJOCO_STEPS = 100_000
# The clustering schedule rule: cluster_freq = n_timesteps / 10, so that every run clusters 10 times
# (the paper: every 1e5 steps in 1e6)
MUJOCO_CLUSTER_FREQ = MUJOCO_STEPS // 10


@dataclass(frozen=True)
class Job:
    """
    One training run.

    :param algo: the RL Zoo algorithm (``mvrl``, ``td3``, ``sac``, ``td3_history``, ``ppo_lstm``)
    :param env: the env id
    :param seed: the training seed (the RL Zoo seeds the evaluation env with it too)
    :param steps: training steps
    :param name: the results folder's name for the algorithm (``oracle`` for TD3 on the fully observed env,
        a variant's name in a tuning suite)
    :param hyperparams: overrides of the hyperparameter file's entry; ``policy_kwargs`` entries are merged
        into the file's ``policy_kwargs``
    :param suite: results go to ``results/<suite>/<name>/`` when set, ``results/<name>/`` otherwise
    """

    algo: str
    env: str
    seed: int
    steps: int
    name: str = ""
    hyperparams: dict[str, Any] = field(default_factory=dict, hash=False)
    suite: str | None = None

    @property
    def folder(self) -> Path:
        """Where the job's results go, relative to the results root."""
        parts = [self.suite] if self.suite else []
        return Path(*parts, self.name or self.algo, f"{self.env}_{self.seed}")


def oracle_env(env_id: str) -> str:
    """
    The fully observed original of a suite env: ``HalfCheetahNoVel-v5`` -> ``HalfCheetah-v5``.

    :param env_id: a suite env id
    :return: the original's id
    """
    for variant in ("NoVel", "NoPos", "Flicker", "Noise", "Missing"):
        if variant in env_id:
            return env_id.replace(variant, "")
    return env_id


def mujoco_jobs(envs: list[str], seeds: list[int], algos: list[str], steps: int = MUJOCO_STEPS) -> list[Job]:
    """
    The jobs of a MuJoCo suite: each algorithm on each env and seed, ``oracle`` on the fully observed original.

    :param envs: env ids
    :param seeds: seeds
    :param algos: algorithm names (``oracle`` included)
    :param steps: training steps
    :return: the jobs, seeds outermost so that a stopped suite has every algorithm on the same seeds
    """
    jobs = []
    for seed in seeds:
        for env in envs:
            for algo in algos:
                if algo == "oracle":
                    jobs.append(Job("td3", oracle_env(env), seed, steps, name="oracle"))
                else:
                    jobs.append(Job(algo, env, seed, steps, hyperparams=mvrl_schedule(algo, steps)))
    return jobs


def mvrl_schedule(algo: str, steps: int) -> dict[str, Any]:
    """
    MVRL's clustering schedule for a budget shorter than the hyperparameter file's: 10 clusterings.

    :param algo: the algorithm
    :param steps: training steps
    :return: the overrides (none for other algorithms and for full budgets)
    """
    return {"cluster_freq": steps // 10} if algo == "mvrl" and steps < 1_000_000 else {}


def tuning_jobs() -> list[Job]:
    """
    The method's tuning runs, on tuning seeds only (never 1 to 5, which the benchmark reports).

    :return: the jobs
    """
    pendulum = {
        # The published default: cluster_freq 1e5 never clusters within 30k steps
        "pendulum_v0": {"cluster_freq": 100_000},
        "pendulum_cluster": {"cluster_freq": 3_000},
        "pendulum_cluster_off": {"cluster_freq": 3_000, "cluster_sample_ratio": 0.0},
        "pendulum_future_action": {"cluster_freq": 3_000, "policy_kwargs": {"future_action": True}},
        "pendulum_history_lr": {"cluster_freq": 3_000, "history_learning_rate": 1e-4},
    }
    cheetah = {
        "cheetah_td3": None,
        "cheetah_v0": {"cluster_freq": 1_000_000},
        "cheetah_lr": {"cluster_freq": 1_000_000, "learning_rate": 1e-3},
        "cheetah_history_lr": {"cluster_freq": 1_000_000, "learning_rate": 1e-3, "history_learning_rate": 1e-4},
        "cheetah_gain": {
            "cluster_freq": 1_000_000,
            "learning_rate": 1e-3,
            "history_learning_rate": 1e-4,
            "policy_kwargs": {"history_gain": 0.1},
        },
    }
    jobs = [
        Job("mvrl", "PendulumNoVel-v1", seed, 30_000, name, overrides, "tuning")
        for seed in (10, 11, 12)
        for name, overrides in pendulum.items()
    ]
    for seed in (100, 101):
        for name, overrides in cheetah.items():
            algo = "td3" if overrides is None else "mvrl"
            jobs.append(Job(algo, "HalfCheetah-v5", seed, MUJOCO_STEPS, name, overrides or {}, "tuning"))
    return jobs


def suite_jobs(suite: str) -> list[Job]:
    """
    The jobs of a named suite.

    :param suite: ``quick``, ``mujoco``, ``full`` or ``tuning``
    :return: the jobs
    """
    if suite == "quick":
        algos = ["mvrl", "td3", "sac", "td3_history", "ppo_lstm"]
        return [Job(algo, "PendulumNoVel-v1", seed, 30_000) for seed in range(1, 6) for algo in algos]
    if suite == "mujoco":
        envs = ["HalfCheetahNoVel-v5", "HopperNoVel-v5", "Walker2dFlicker-v5"]
        jobs = mujoco_jobs(envs, [1, 2, 3], ["mvrl", "td3", "sac", "td3_history", "oracle"])
        # No regret: MVRL on the fully observed originals, beside the oracle's runs
        return jobs + mujoco_jobs([oracle_env(env) for env in envs], [1, 2, 3], ["mvrl"])
    if suite == "full":
        envs = [
            f"{body}{variant}-v5"
            for body in ("HalfCheetah", "Hopper", "Walker2d", "Ant")
            for variant in ("NoVel", "NoPos", "Flicker", "Noise", "Missing")
        ]
        return mujoco_jobs(envs, [1, 2, 3, 4, 5], ["mvrl", "td3", "sac", "td3_history", "oracle"], steps=1_000_000)
    if suite == "tuning":
        return tuning_jobs()
    raise ValueError(f"Unknown suite {suite!r}: choose quick, mujoco, full or tuning.")


def file_entry(algo: str, env: str) -> dict[str, Any]:
    """
    The hyperparameter file's entry for ``env`` (or its ``default`` entry), as ``train.py`` would read it.

    :param algo: the algorithm
    :param env: the env id
    :return: the entry
    """
    with open(ROOT / "hyperparams" / f"{algo}.yml") as file:
        entries = yaml.safe_load(file)
    return entries.get(env, entries.get("default", {}))


def hyperparams_arguments(job: Job) -> list[str]:
    """
    ``--hyperparams key:value ...`` for the job's overrides, with ``policy_kwargs`` merged into the file's.

    :param job: the job
    :return: the command-line arguments (none without overrides)
    """
    overrides = dict(job.hyperparams)
    if "policy_kwargs" in overrides:
        in_file = file_entry(job.algo, job.env).get("policy_kwargs", "dict()")
        # The RL Zoo evaluates the file's string as Python: the same dict(...) call, read without running it
        call = ast.parse(in_file, mode="eval").body
        assert isinstance(call, ast.Call) and not call.args, f"unexpected policy_kwargs in the file: {in_file}"
        merged = {keyword.arg: ast.literal_eval(keyword.value) for keyword in call.keywords}
        overrides["policy_kwargs"] = {**merged, **overrides["policy_kwargs"]}
    # The RL Zoo evaluates each value as Python
    return ["--hyperparams", *(f"{key}:{value!r}" for key, value in overrides.items())] if overrides else []


def commit() -> str:
    """The commit the jobs run, with ``-dirty`` when tracked files differ from it."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    dirty = subprocess.run(
        ["git", "diff", "--quiet", "HEAD", "--", "sb3_mvrl", "hyperparams", "train.py"], cwd=ROOT
    ).returncode
    return head + ("-dirty" if dirty else "")


def run_job(job: Job, results: Path, logs: Path, threads: int = 1) -> dict[str, Any]:
    """
    Train one job through ``train.py`` and write its results folder.

    :param job: the job
    :param results: the results root
    :param logs: the root of the RL Zoo log folders (models, replay buffers: not kept with the results)
    :param threads: torch threads
    :return: the job's record (also written to ``run.json``)
    """
    log_folder = logs / job.folder
    # A job stopped half-way left a folder behind: start it again from scratch
    shutil.rmtree(log_folder, ignore_errors=True)
    command = [
        sys.executable,
        str(ROOT / "train.py"),
        *("--algo", job.algo, "--env", job.env, "--seed", str(job.seed), "-n", str(job.steps)),
        *("--eval-freq", "5000", "--eval-episodes", "10", "--n-eval-envs", "1"),
        *("--num-threads", str(threads), "-f", str(log_folder), "--log-interval", "-1"),
        *hyperparams_arguments(job),
    ]
    start = time.time()
    completed = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    if completed.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{completed.stderr[-3000:]}")
    seconds = time.time() - start
    (run_folder,) = log_folder.glob(f"{job.algo}/{job.env}_*")
    out = results / job.folder
    out.mkdir(parents=True, exist_ok=True)
    shutil.copy(run_folder / "evaluations.npz", out / "evaluations.npz")
    shutil.copy(run_folder / job.env / "config.yml", out / "config.yml")
    returns = np.load(out / "evaluations.npz")["results"].mean(axis=1)
    record = {
        "algo": job.algo,
        "name": job.name or job.algo,
        "env": job.env,
        "seed": job.seed,
        "steps": job.steps,
        "hyperparams": job.hyperparams,
        "final": float(returns[-1]),
        "last5": float(returns[-5:].mean()),
        "seconds": round(seconds, 1),
        "threads": threads,
        "commit": commit(),
        "machine": machine(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    (out / "run.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("suite", choices=["quick", "mujoco", "full", "tuning"])
    parser.add_argument("--jobs", type=int, default=2, help="jobs at a time")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per job")
    parser.add_argument("--only", nargs="+", default=[], help="run only jobs whose name starts with one of these")
    parser.add_argument("--seeds", nargs="+", type=int, default=[], help="run only these seeds")
    parser.add_argument("--dry-run", action="store_true", help="list the jobs and what is done")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--logs", type=Path, default=ROOT / "logs" / "benchmarks")
    args = parser.parse_args()
    jobs = [
        job
        for job in suite_jobs(args.suite)
        if (not args.only or (job.name or job.algo).startswith(tuple(args.only)))
        and (not args.seeds or job.seed in args.seeds)
    ]
    todo = [job for job in jobs if not (args.results / job.folder / "run.json").exists()]
    if args.dry_run:
        for job in jobs:
            print(f"{'todo' if job in todo else 'done'}  {job.folder}  {job.steps} steps  {job.hyperparams or ''}")
        print(f"{len(jobs) - len(todo)} of {len(jobs)} done")
        return

    def run_and_report(job: Job) -> bool:
        try:
            record = run_job(job, args.results, args.logs, args.threads)
        except RuntimeError as error:
            print(f"{job.folder}: {error}", flush=True)
            return False
        print(
            f"{job.folder}: final {record['final']:.1f}, last 5 {record['last5']:.1f}, {record['seconds']:.0f} s", flush=True
        )
        return True

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        succeeded = list(pool.map(run_and_report, todo))
    if not all(succeeded):
        sys.exit(f"{succeeded.count(False)} of {len(todo)} jobs failed")


if __name__ == "__main__":
    main()
