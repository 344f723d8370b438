"""
Run a benchmark suite: every (algorithm, env, seed) job of the suite through the RL Zoo's ``train.py``, with the
hyperparameters of ``hyperparams/ALGO.yml`` and the RL Zoo's evaluation (deterministic, every 5k steps, 10
episodes on a separate env).

Each finished job leaves its ``evaluations.npz``, ``config.yml`` and a ``run.json`` (commit, machine, processor,
library versions, threads, wall time, final and last-5 returns, and for MVRL how many times it clustered) in
``benchmarks/results/<algo>/<env_id>_<seed>/`` (a suite with variants, such as ``tuning``, in
``benchmarks/results/<suite>/<variant>/<env_id>_<seed>/``). A job whose ``run.json`` exists is skipped, so a suite
can be run over several sittings; ``--dry-run`` lists the jobs and what is done. A ``run.json`` that recorded other
steps or settings than the job's today is listed as ``differs`` and kept, not rerun, unless ``--rerun-differing``.
A job being run holds a ``.running`` file in its results folder, locked (``flock``) as long as its ``run.py``
lives, so that two sittings on this machine never run the same job and a stopped one's jobs are taken over.

Jobs run as local subprocesses, ``--jobs`` at a time, or with ``--backend ray`` as Ray tasks of one CPU each,
on a local Ray instance or on the cluster at ``--address``; either way the results come back to this
machine's results folder.

A job longer than ``--checkpoint-freq`` steps writes resumable checkpoints, and the same command resumes it. Locally,
SIGTERM to ``run.py`` reaches its jobs: each writes a checkpoint and stops, and no job starts after; SIGUSR1 asks
each running job for a checkpoint now, and training goes on.

    python benchmarks/run.py quick --jobs 2
    python benchmarks/run.py tuning --only 'pendulum_*' --dry-run
    python benchmarks/run.py mujoco --only td3 oracle --envs 'HalfCheetah*' --seeds 1
    python benchmarks/run.py mujoco --backend ray --address HEAD_NODE:6379
"""

import argparse
import ast
import contextlib
import fcntl
import fnmatch
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import yaml
from results_io import commit, machine, packages, processor
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_mvrl.common import defaults
from sb3_mvrl.common.checkpoints import HISTORY_INPUT_SCALE, latest_checkpoint
from sb3_mvrl.envs.registration import VARIANTS, base_env_id

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"
LOGS = ROOT / "logs" / "benchmarks"
MUJOCO_STEPS = 100_000
# The long suite: the budget users run, evaluated every 2e4 steps
LONG_STEPS = 1_000_000
LONG_EVAL_FREQ = 20_000
# Steps between two resumable checkpoints of a job (a shorter job writes none)
CHECKPOINT_FREQ = 50_000
CHECKPOINT = "checkpoint"
# The clustering schedule rule: cluster_freq = n_timesteps / 10, so that every run with clustering on clusters 10 times
# (the paper: every 1e5 steps in 1e6)
CLUSTERINGS_PER_RUN = 10
MUJOCO_CLUSTER_FREQ = MUJOCO_STEPS // CLUSTERINGS_PER_RUN
# The reported seeds of the mujoco suite
MUJOCO_SEEDS = [1, 2, 3, 4, 5]
# The paper's share of cluster-balanced samples (MVRL's default is 0: clustering off)
PAPER_CLUSTER_SAMPLE_RATIO = 0.15


@dataclass(frozen=True)
class Job:
    """
    One training run.

    :param algo: the RL Zoo algorithm (``mvrl``, ``mvsac``, ``td3``, ``sac``, ``td3_history``, ``ppo_lstm``)
    :param env: the env id
    :param seed: the training seed (the RL Zoo seeds the evaluation env with it too)
    :param steps: training steps
    :param name: the results folder's name for the algorithm (``oracle`` for TD3 on the fully observed env,
        ``mvrl_clustering`` for MVRL with clustering on, a variant's name in a tuning suite)
    :param hyperparams: overrides of the hyperparameter file's entry; ``policy_kwargs`` entries are merged
        into the file's ``policy_kwargs``
    :param suite: results go to ``results/<suite>/<name>/`` when set, ``results/<name>/`` otherwise
    :param eval_freq: steps between two evaluations
    """

    algo: str
    env: str
    seed: int
    steps: int
    name: str = ""
    hyperparams: dict[str, Any] = field(default_factory=dict, hash=False)
    suite: str | None = None
    eval_freq: int = 5_000

    @property
    def folder(self) -> Path:
        """Where the job's results go, relative to the results root."""
        parts = [self.suite] if self.suite else []
        return Path(*parts, self.name or self.algo, f"{self.env}_{self.seed}")


def clustering_on(steps: int) -> dict[str, Any]:
    """
    MVRL's overrides for clustering on (off by default since the tuning runs of docs/design.md): the paper's
    share of cluster-balanced samples, and the schedule rule, 10 clusterings in the budget.

    :param steps: training steps
    :return: the overrides
    """
    return {"cluster_freq": steps // CLUSTERINGS_PER_RUN, "cluster_sample_ratio": PAPER_CLUSTER_SAMPLE_RATIO}


def suite_job(algo: str, env: str, seed: int, steps: int, suite: str | None = None) -> Job:
    """
    One job of a suite, by the name its results folder has.

    :param algo: an RL Zoo algorithm, ``oracle`` (TD3 on the fully observed original) or ``mvrl_clustering``
        (MVRL with clustering on, :func:`clustering_on`)
    :param env: the env id
    :param seed: the seed
    :param steps: training steps
    :param suite: the results subfolder
    :return: the job
    """
    if algo == "oracle":
        return Job("td3", base_env_id(env), seed, steps, name="oracle", suite=suite)
    if algo == "mvrl_clustering":
        return Job("mvrl", env, seed, steps, name=algo, hyperparams=clustering_on(steps), suite=suite)
    return Job(algo, env, seed, steps, suite=suite)


def mujoco_jobs(
    envs: list[str], seeds: list[int], algos: list[str], steps: int = MUJOCO_STEPS, suite: str | None = None
) -> list[Job]:
    """
    The jobs of a MuJoCo suite: each algorithm on each env and seed, ``oracle`` on the fully observed original
    (once per original, however many of its variants the suite has).

    :param envs: env ids
    :param seeds: seeds
    :param algos: names as :func:`suite_job` takes them
    :param steps: training steps
    :param suite: the results subfolder, for a budget other than the 1e5 steps of the ``mujoco`` suite
    :return: the jobs, seeds outermost so that a stopped suite has every algorithm on the same seeds
    """
    jobs: list[Job] = []
    for seed in seeds:
        for env in envs:
            for algo in algos:
                job = suite_job(algo, env, seed, steps, suite)
                if job not in jobs:
                    jobs.append(job)
    return jobs


# The defaults of commit a562d46: one learning rate for everything, history features at unit scale, clustering on.
# The tuning runs had clustering on whenever cluster_freq fell within the budget (the default until the runs of
# docs/design.md turned it off), so both bases name the ratio
PUBLISHED: dict[str, Any] = {
    "learning_rate": 3e-4,
    "history_learning_rate": None,
    "cluster_sample_ratio": PAPER_CLUSTER_SAMPLE_RATIO,
    "policy_kwargs": {"history_gain": 1.0, "history_unit_scale": False},
}
# The fix for the regret on fully observed tasks, the default from commit 34e5eed to 48d4c2a: the heads at TD3's
# rate, the history encoder slower, its features starting near closed. It lost on the partially observed task
REGRET_FIX: dict[str, Any] = {
    "learning_rate": 1e-3,
    "history_learning_rate": 1e-4,
    "cluster_sample_ratio": PAPER_CLUSTER_SAMPLE_RATIO,
    "policy_kwargs": {"history_gain": 0.1, "history_unit_scale": False},
}


# MVRL's class defaults from 1adca98 until the unit scale became one (defaults' version 1), every one named (the RL
# Zoo files set history_unit_scale per task then, so it is named too): the base of the input-scaling runs
DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,
    "history_learning_rate": None,
    "cluster_sample_ratio": 0.0,
    "policy_kwargs": {"history_gain": 1.0, "history_unit_scale": False},
}


# The second input-scaling candidate (docs/design.md, "The next candidate"): each observed dimension divided by
# max(1, RMS / 2), the RMS fitted once on the exploration steps
FIXED_SCALE: dict[str, Any] = {"history_unit_scale": True, "history_scale_bound": 2.0, "history_scale_fixed": True}
# The first candidate, the unit scale as it was: max(1, RMS), the RMS running over the training batches
RUNNING_UNIT_SCALE: dict[str, Any] = {"history_unit_scale": True, "history_scale_bound": 1.0, "history_scale_fixed": False}


def settings(base: dict[str, Any], **overrides: Any) -> dict[str, Any]:
    """
    :param base: :data:`PUBLISHED`, :data:`REGRET_FIX`, :data:`NO_FUTURE` or :data:`WITH_FUTURE`
    :param overrides: settings that replace the base's (``policy_kwargs`` merged)
    :return: the variant's hyperparameters, every tuned setting explicit so that they do not follow the defaults
    """
    policy_kwargs = {**base["policy_kwargs"], **overrides.pop("policy_kwargs", {})}
    return {**base, **overrides, "policy_kwargs": policy_kwargs}


HISTORY_PRESENT = ("history", "present")
# The RL Zoo's `normalize` setting: VecNormalize on the observations only
NORM_OBS = {"norm_obs": True, "norm_reward": False}
# Everything but the history encoder (heads, present MLP, future head) at TD3's rate for HalfCheetah (td3.yml)
FAST_HEADS: dict[str, Any] = {"learning_rate": 1e-3, "history_learning_rate": 3e-4}
# REGRET_FIX without the future head: the candidate default that the partially observed task turned down
# (docs/design.md); clustering keeps its three views, which do not depend on the head
NO_FUTURE = settings(REGRET_FIX, policy_kwargs={"views": HISTORY_PRESENT})
# REGRET_FIX with the future head named, so that the runs do not follow a later change of the default views
WITH_FUTURE = settings(REGRET_FIX, policy_kwargs={"views": ("history", "present", "future")})


def tuning_jobs() -> list[Job]:
    """
    The method's tuning runs, on tuning seeds only (never 1 to 5, which the benchmark reports).

    :return: the jobs
    """
    # cluster_freq 1e6 (1e5 on Pendulum) never clusters within the budget: clustering inactive, as published
    off = 1_000_000
    symlog_both = {"history_symlog": True, "future_symlog": True}
    cheetah = {
        "cheetah_td3": None,
        "cheetah_v0": settings(PUBLISHED, cluster_freq=off),
        "cheetah_lr": settings(PUBLISHED, cluster_freq=off, learning_rate=1e-3),
        "cheetah_history_lr": settings(PUBLISHED, cluster_freq=off, learning_rate=1e-3, history_learning_rate=1e-4),
        "cheetah_gain": settings(REGRET_FIX, cluster_freq=off),
        "cheetah_gain0": settings(REGRET_FIX, cluster_freq=off, policy_kwargs={"history_gain": 0.0}),
        # The future head as an auxiliary loss only: its prediction is no input of the actor and the critic
        "cheetah_aux_future": settings(REGRET_FIX, cluster_freq=off, policy_kwargs={"future_features": False}),
        "cheetah_gain0_no_future": settings(
            REGRET_FIX, cluster_freq=off, policy_kwargs={"history_gain": 0.0, "views": HISTORY_PRESENT}
        ),
        # The published settings clustering 10 times, as mvrl_clustering in the benchmark
        "cheetah_v0_cluster": settings(PUBLISHED, cluster_freq=MUJOCO_CLUSTER_FREQ),
        # The regret fix without the future head, clustering 10 times as in the benchmark
        "cheetah_new": settings(NO_FUTURE, cluster_freq=MUJOCO_CLUSTER_FREQ),
        # The future head's targets standardised by their running statistics, at the defaults
        "cheetah_norm": settings(PUBLISHED, cluster_freq=off, policy_kwargs={"normalize_future": True}),
        # The history GRU on symlog of the observations: the velocities saturate its gates otherwise
        "cheetah_symlog": settings(PUBLISHED, cluster_freq=off, policy_kwargs={"history_symlog": True}),
        # And the future head's next-observation targets through symlog: the velocities dominate its loss otherwise
        "cheetah_symlog_future": settings(PUBLISHED, cluster_freq=off, policy_kwargs=symlog_both),
        # SB3's own answer to observations of unequal scale: VecNormalize on the observations (not the reward), which
        # the history windows and the present MLP then both read
        "cheetah_vecnorm": settings(PUBLISHED, cluster_freq=off, normalize=NORM_OBS),
        # And the heads at TD3's rate on this task (td3.yml), the history encoder keeping the rate it has in both tasks
        "cheetah_vecnorm_fast_heads": settings(PUBLISHED, cluster_freq=off, normalize=NORM_OBS, **FAST_HEADS),
        # The history GRU reading each observed dimension divided by max(1, its running RMS): the velocities brought to
        # unit scale, the small dimensions read exactly as they are (unlike symlog and VecNormalize)
        "cheetah_unit_scale": settings(PUBLISHED, cluster_freq=off, policy_kwargs=RUNNING_UNIT_SCALE),
        # Standardised targets at a tenth of the weight: about the published loss's weight on HalfCheetahNoVel-v5,
        # whose raw targets have a mean square near 0.16 (benchmarks/results/future_target_scale.jsonl)
        "cheetah_norm_coef": settings(PUBLISHED, cluster_freq=off, future_coef=0.1, policy_kwargs={"normalize_future": True}),
        # The future head's loss kept out of the present MLP (it trains the history encoder only), at the defaults
        "cheetah_future_no_present": settings(PUBLISHED, cluster_freq=off, policy_kwargs={"future_trains_present": False}),
    }
    pendulum = {
        "pendulum_v0": settings(PUBLISHED, cluster_freq=100_000),
        "pendulum_cluster": settings(PUBLISHED, cluster_freq=3_000),
        "pendulum_cluster_off": settings(PUBLISHED, cluster_freq=3_000, cluster_sample_ratio=0.0),
        "pendulum_future_action": settings(PUBLISHED, cluster_freq=3_000, policy_kwargs={"future_action": True}),
        "pendulum_history_lr": settings(PUBLISHED, cluster_freq=3_000, learning_rate=1e-3, history_learning_rate=1e-4),
        "pendulum_gain": settings(REGRET_FIX, cluster_freq=3_000),
        "pendulum_gain0": settings(REGRET_FIX, cluster_freq=3_000, policy_kwargs={"history_gain": 0.0}),
        "pendulum_new": settings(NO_FUTURE, cluster_freq=3_000),
        "pendulum_future_no_present": settings(PUBLISHED, cluster_freq=3_000, policy_kwargs={"future_trains_present": False}),
    }
    # The partially observed task, where a new default must keep the published one's results
    cheetah_novel = {
        "novelcheetah_v0": settings(PUBLISHED, cluster_freq=off),
        "novelcheetah_new": settings(NO_FUTURE, cluster_freq=MUJOCO_CLUSTER_FREQ),
        "novelcheetah_new_off": settings(NO_FUTURE, cluster_freq=MUJOCO_CLUSTER_FREQ, cluster_sample_ratio=0.0),
        # Does the future head pay on the task whose observation lacks the velocities? With and without it, at the
        # published settings and at the regret fix's
        "novelcheetah_with_future": settings(WITH_FUTURE, cluster_freq=MUJOCO_CLUSTER_FREQ),
        "novelcheetah_v0_no_future": settings(PUBLISHED, cluster_freq=off, policy_kwargs={"views": HISTORY_PRESENT}),
        # Clustering measured at the published settings: novelcheetah_v0 with clustering every 1e4 steps
        "novelcheetah_v0_cluster": settings(PUBLISHED, cluster_freq=MUJOCO_CLUSTER_FREQ),
        "novelcheetah_norm": settings(PUBLISHED, cluster_freq=off, policy_kwargs={"normalize_future": True}),
        "novelcheetah_symlog": settings(PUBLISHED, cluster_freq=off, policy_kwargs={"history_symlog": True}),
        "novelcheetah_symlog_future": settings(PUBLISHED, cluster_freq=off, policy_kwargs=symlog_both),
        "novelcheetah_vecnorm": settings(PUBLISHED, cluster_freq=off, normalize=NORM_OBS),
        "novelcheetah_vecnorm_fast_heads": settings(PUBLISHED, cluster_freq=off, normalize=NORM_OBS, **FAST_HEADS),
        "novelcheetah_unit_scale": settings(PUBLISHED, cluster_freq=off, policy_kwargs=RUNNING_UNIT_SCALE),
        "novelcheetah_norm_coef": settings(
            PUBLISHED, cluster_freq=off, future_coef=0.1, policy_kwargs={"normalize_future": True}
        ),
        "novelcheetah_future_no_present": settings(
            PUBLISHED, cluster_freq=off, policy_kwargs={"future_trains_present": False}
        ),
    }
    # Variants whose rule (docs/design.md) reads seeds 102 and 103 of HalfCheetahNoVel-v5 too
    extra_seeds = {
        "novelcheetah_v0": (102, 103),
        "novelcheetah_v0_cluster": (102, 103),
        "novelcheetah_symlog": (102, 103),
        "novelcheetah_symlog_future": (102, 103),
        "novelcheetah_vecnorm": (102, 103),
        "novelcheetah_vecnorm_fast_heads": (102, 103),
        "novelcheetah_unit_scale": (102, 103),
        # HalfCheetah-v5's second look at the default against TD3
        "cheetah_td3": (102, 103),
    }
    # The long runs first, so that two workers finish together
    jobs = [
        Job("td3" if overrides is None else "mvrl", env, seed, MUJOCO_STEPS, name, overrides or {}, "tuning")
        for env, variants in (("HalfCheetah-v5", cheetah), ("HalfCheetahNoVel-v5", cheetah_novel))
        for name, overrides in variants.items()
        for seed in (100, 101, *extra_seeds.get(name, ()))
    ]
    # The oracle's TD3 at MVRL's learning rate and tau: how much of MVRL's lead on Walker2d-v5 (docs/benchmarks.md)
    # those two settings alone give; beside TD3 at its own settings on the same seed
    walker = {"walker_td3_mvrl_rates": {"learning_rate": 3e-4, "tau": 0.02}, "walker_td3": {}}
    jobs += [Job("td3", "Walker2d-v5", 100, MUJOCO_STEPS, name, overrides, "tuning") for name, overrides in walker.items()]
    # The GRU's input scaling as a class default (docs/design.md, "One input scaling for every task"): the defaults
    # with the raw observations, beside the candidates, on Walker2dFlicker-v5 (seeds 100 to 102) and on the two fully
    # observed originals that had no tuning run (seeds 100 and 101), with TD3. The running unit scale failed the rule
    # on HalfCheetahNoVel-v5, so its runs on these tasks (and HopperNoVel-v5's, where the next candidate is the raw
    # default bit for bit) are not needed
    for env, prefix, seeds in (
        ("Walker2dFlicker-v5", "flickerwalker", (100, 101, 102)),
        ("Hopper-v5", "hopper", (100, 101)),
        ("Walker2d-v5", "walker", (100, 101)),
    ):
        jobs += [Job("mvrl", env, seed, MUJOCO_STEPS, f"{prefix}_raw", settings(DEFAULTS), "tuning") for seed in seeds]
        if env in ("Hopper-v5", "Walker2d-v5"):
            # walker_td3 has seed 100 above: the same job, listed once
            jobs += [
                Job("td3", env, seed, MUJOCO_STEPS, f"{prefix}_td3", {}, "tuning")
                for seed in seeds
                if seed != 100 or env != "Walker2d-v5"
            ]
    # The next candidate, a scale fixed after exploration with a bound of 2 (docs/design.md), on the tasks where it acts.
    # On HalfCheetahNoVel-v5, HopperNoVel-v5 and Hopper-v5 it fits a divisor of exactly 1 in every dimension on each
    # tuning seed and trains bit for bit as the raw default (benchmarks/results/scale_check.jsonl): there the raw
    # runs are its runs
    fixed_scale = settings(DEFAULTS, policy_kwargs=FIXED_SCALE)
    for env, prefix, seeds in (
        ("Walker2dFlicker-v5", "flickerwalker", (100, 101, 102)),
        ("Walker2d-v5", "walker", (100, 101)),
        # Seeds 102 and 103 for the second look (docs/design.md): 89.7% of TD3 on the first two
        ("HalfCheetah-v5", "cheetah", (100, 101, 102, 103)),
    ):
        jobs += [Job("mvrl", env, seed, MUJOCO_STEPS, f"{prefix}_fixed_scale", fixed_scale, "tuning") for seed in seeds]
    jobs += [
        Job("mvrl", "PendulumNoVel-v1", seed, 30_000, name, overrides, "tuning")
        for name, overrides in pendulum.items()
        for seed in (10, 11, 12)
    ]
    # MVSAC's encoder ownership (docs/design.md, "Who trains MVSAC's encoder"): one encoder trained by the critic and
    # future losses, read detached by the actor (the default), against an encoder of the actor's own
    ownership = {
        "pendulum_mvsac_shared": {"policy_kwargs": {"share_features_extractor": True, "history_unit_scale": False}},
        "pendulum_mvsac_own_encoder": {"policy_kwargs": {"share_features_extractor": False, "history_unit_scale": False}},
    }
    jobs += [
        Job("mvsac", "PendulumNoVel-v1", seed, 30_000, name, overrides, "tuning")
        for seed in (10, 11, 12)
        for name, overrides in ownership.items()
    ]
    # n-step returns (docs/design.md, "n-step returns"): the default's one-step target against n_steps=3, on 5 tuning
    # seeds, at the class defaults (the fixed scale among them) named, so that the runs follow no later change of them
    nstep = {n: {"n_steps": n, "policy_kwargs": FIXED_SCALE} for n in (1, 3)}
    return jobs + [
        Job("mvrl", "PendulumNoVel-v1", seed, 30_000, f"pendulum_nstep{n}", nstep[n], "tuning")
        for seed in (10, 11, 12, 13, 14)
        for n in (1, 3)
    ]


SUITES = ("quick", "mujoco", "ablation", "full", "tuning", "long", "smoke")


def long_jobs() -> list[Job]:
    """
    The ``long`` suite: the mujoco suite's protocol at 1e6 steps, MVRL at the class defaults, in the order of the
    questions it answers (recovering the state, no regret on a state, against the frame stack, MVSAC), seed 1 of every
    group before seed 2 of the first two.

    :return: the jobs
    """
    # mvrl.yml's HalfCheetah-v5 entry sets its own input scale: the class defaults named, so that the run follows no
    # later change of them either
    class_defaults = {"policy_kwargs": {"history_unit_scale": True, "history_scale_bound": 2.0, "history_scale_fixed": True}}
    groups = [
        [("mvrl", "HalfCheetahNoVel-v5"), ("oracle", "HalfCheetahNoVel-v5")],
        [("mvrl", "HopperNoVel-v5"), ("oracle", "HopperNoVel-v5")],
        [("mvrl_defaults", "HalfCheetah-v5"), ("mvrl", "HalfCheetah-v5")],
        [("td3_history", "HalfCheetahNoVel-v5")],
        [("mvrl", "Walker2dFlicker-v5"), ("oracle", "Walker2dFlicker-v5")],
        [("mvsac", "HalfCheetahNoVel-v5")],
    ]
    order = [(1, group) for group in groups] + [(2, group) for group in groups[:2]]
    jobs = []
    for seed, group in order:
        for name, env in group:
            if name == "mvrl_defaults":
                job = Job("mvrl", env, seed, LONG_STEPS, name, class_defaults, "long")
            else:
                job = suite_job(name, env, seed, LONG_STEPS, "long")
            jobs.append(replace(job, eval_freq=LONG_EVAL_FREQ))
    return jobs


def suite_jobs(suite: str) -> list[Job]:
    """
    The jobs of a named suite (``smoke``: three tiny jobs that check the runner and its backends).

    :param suite: one of :data:`SUITES`
    :return: the jobs
    """
    if suite == "quick":
        algos = ["mvrl", "mvrl_clustering", "mvsac", "td3", "sac", "td3_history", "ppo_lstm"]
        return [suite_job(algo, "PendulumNoVel-v1", seed, 30_000) for seed in range(1, 6) for algo in algos]
    if suite == "mujoco":
        envs = ["HalfCheetahNoVel-v5", "HopperNoVel-v5", "Walker2dFlicker-v5"]
        # Five seeds, for rliable's IQM and probability of improvement (seeds 4 and 5 came after 1 to 3)
        algos = ["mvrl", "mvrl_clustering", "mvsac", "td3", "sac", "td3_history", "oracle"]
        jobs = mujoco_jobs(envs, MUJOCO_SEEDS, algos)
        # No regret: MVRL on the fully observed originals, beside the oracle's runs; MVSAC beside SAC on HalfCheetah-v5
        jobs += mujoco_jobs([base_env_id(env) for env in envs], MUJOCO_SEEDS, ["mvrl"])
        return jobs + mujoco_jobs(["HalfCheetah-v5"], MUJOCO_SEEDS, ["mvsac", "sac"])
    if suite == "full":
        envs = [f"{body}{variant}-v5" for body in ("HalfCheetah", "Hopper", "Walker2d", "Ant") for variant in VARIANTS]
        algos = ["mvrl", "mvrl_clustering", "mvsac", "td3", "sac", "td3_history", "oracle"]
        return mujoco_jobs(envs, [1, 2, 3, 4, 5], algos, 1_000_000, "full")
    if suite == "ablation":
        return ablation_jobs()
    if suite == "tuning":
        return tuning_jobs()
    if suite == "long":
        return long_jobs()
    if suite == "smoke":
        tiny = {"learning_starts": 100, "buffer_size": 1_000, "policy_kwargs": {"net_arch": [16]}}
        jobs = [Job(algo, "Pendulum-v1", 1, 400, hyperparams=tiny, suite="smoke", eval_freq=200) for algo in ("td3", "mvrl")]
        clustering = {**tiny, **clustering_on(400)}
        return [*jobs, Job("mvrl", "Pendulum-v1", 1, 400, "mvrl_clustering", clustering, "smoke", eval_freq=200)]
    raise ValueError(f"Unknown suite {suite!r}: choose one of {SUITES}.")


def ablation_jobs() -> list[Job]:
    """
    MVRL with each view off in turn and with clustering on, beside the default, on the reported seeds.

    :return: the jobs
    """
    variants: dict[str, dict[str, Any]] = {
        "mvrl_no_history": {"policy_kwargs": {"views": ("present", "future")}},
        "mvrl_no_present": {"policy_kwargs": {"views": ("history", "future")}},
        "mvrl_no_future": {"policy_kwargs": {"views": ("history", "present")}},
    }
    tasks = [("PendulumNoVel-v1", 30_000, range(1, 6)), ("HalfCheetahNoVel-v5", MUJOCO_STEPS, range(1, 4))]
    # The default and clustering on are the quick and mujoco suites' own MVRL jobs (the same folders: run once)
    return [
        job
        for env, steps, seeds in tasks
        for seed in seeds
        for job in (
            suite_job("mvrl", env, seed, steps),
            suite_job("mvrl_clustering", env, seed, steps),
            *(Job("mvrl", env, seed, steps, name, overrides, "ablation") for name, overrides in variants.items()),
        )
    ]


# The variable that points train.py at other hyperparameter files (sb3_mvrl.zoo.HYPERPARAMS_ENV_VAR: not imported, since
# sb3_mvrl.zoo imports the RL Zoo, which registers its own PendulumNoVel-v1 over ours)
HYPERPARAMS_ENV_VAR = "SB3_MVRL_HYPERPARAMS"
# Environment variables of the launching machine that a Ray worker's train.py needs as the local one has them
RAY_ENV_VARS = (HYPERPARAMS_ENV_VAR, "MUJOCO_GL")


def hyperparams_folder() -> Path:
    """
    :return: the folder of the hyperparameter files that ``train.py`` reads: ``$SB3_MVRL_HYPERPARAMS``, or this
        checkout's ``hyperparams/``
    """
    return Path(os.environ.get(HYPERPARAMS_ENV_VAR) or ROOT / "hyperparams")


def file_entry(algo: str, env: str) -> dict[str, Any]:
    """
    The hyperparameter file's entry for ``env`` (or its ``default`` entry), as ``train.py`` would read it.

    :param algo: the algorithm
    :param env: the env id
    :return: the entry
    """
    with open(hyperparams_folder() / f"{algo}.yml") as file:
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


@dataclass
class JobResult:
    """
    What a finished job sends back: its record and its results files, by name.

    :param job: the job
    :param record: the ``run.json`` record
    :param files: ``evaluations.npz`` and ``config.yml``, as bytes
    """

    job: Job
    record: dict[str, Any]
    files: dict[str, bytes]


class JobStopped(Exception):
    """A job's ``train.py`` stopped at SIGTERM after a checkpoint: not finished, and the same command resumes it."""


# The train.py processes of this run.py, each with whether it writes checkpoints, to pass a signal on to
_children: dict[subprocess.Popen, bool] = {}
# Re-entrant: the signal handler takes it in the main thread, which may hold it already (run_job called there)
_children_lock = threading.RLock()
# Set at SIGTERM: no job starts after it
_stopping = threading.Event()


def forward_signal(number: int, frame: FrameType | None) -> None:
    """
    Pass a signal on to the running ``train.py`` processes of this process, and let this process go on until they end.
    SIGTERM goes to every one (a job that writes checkpoints writes one and exits; one that does not just stops), and
    no job starts after it. SIGUSR1 goes to the jobs that write checkpoints (each writes one now and goes on); to the
    others it would be the end.

    :param number: the signal
    :param frame: unused
    """
    if number == signal.SIGTERM:
        _stopping.set()
    with _children_lock:
        children = [child for child, resumable in _children.items() if resumable or number == signal.SIGTERM]
    for child in children:
        with contextlib.suppress(ProcessLookupError):
            child.send_signal(number)


def checkpoint_folder(job: Job, checkpoints: Path) -> Path:
    """
    :param job: the job
    :param checkpoints: the root of the checkpoint folders (the results root by default)
    :return: the job's own checkpoint folder
    """
    return checkpoints / job.folder / CHECKPOINT


def checkpointing(job: Job, checkpoint_freq: int) -> bool:
    """
    :param job: the job
    :param checkpoint_freq: steps between two checkpoints (0: none)
    :return: whether the job writes checkpoints (a job of at most ``checkpoint_freq`` steps has nothing to resume)
    """
    return 0 < checkpoint_freq < job.steps


def train_command(job: Job, log_folder: Path, threads: int, root: Path) -> list[str]:
    """
    :param job: the job
    :param log_folder: the RL Zoo log folder of the run
    :param threads: torch threads
    :param root: the checkout whose ``train.py`` runs
    :return: the ``train.py`` command line of the job, without checkpoints
    """
    return [
        sys.executable,
        str(root / "train.py"),
        *("--algo", job.algo, "--env", job.env, "--seed", str(job.seed), "-n", str(job.steps)),
        *("--eval-freq", str(job.eval_freq), "--eval-episodes", "10", "--n-eval-envs", "1"),
        *("--num-threads", str(threads), "-f", str(log_folder), "--log-interval", "-1"),
        *hyperparams_arguments(job),
    ]


def run_job(
    job: Job,
    logs: Path,
    threads: int = 1,
    root: Path | None = None,
    checkpoint_freq: int = 0,
    checkpoints: Path | None = None,
    lock: int | None = None,
) -> JobResult:
    """
    Train one job through ``train.py``; on a Ray worker too, where nothing but the returned value comes back.

    With checkpoints, a job resumes from the newest complete checkpoint in its checkpoint folder, if any
    (``train.py --checkpoint-freq``): its evaluations then cover the whole run, and ``resumed_at`` lists the steps of
    every resume.

    :param job: the job
    :param logs: the root of the RL Zoo log folders (models, replay buffers: not kept with the results)
    :param threads: torch threads
    :param root: the checkout to run (None: this one)
    :param checkpoint_freq: steps between two checkpoints (0: none; see :func:`checkpointing`)
    :param checkpoints: the root of the checkpoint folders, a path that this worker reaches (shared on a cluster)
    :param lock: the descriptor of the job's claim (:func:`claim`), which ``train.py`` inherits: the claim then lasts
        as long as the training does, even if this process is killed first
    :return: the record and the results files
    """
    root = root or ROOT
    log_folder = logs / job.folder
    # A job stopped half-way left a folder behind: its checkpoint, not this folder, is what it resumes from
    shutil.rmtree(log_folder, ignore_errors=True)
    resumable = checkpointing(job, checkpoint_freq) and checkpoints is not None
    checkpoint_arguments: list[str] = []
    seconds_before = 0.0
    if resumable:
        assert checkpoints is not None
        folder = checkpoint_folder(job, checkpoints)
        checkpoint_arguments = ["--checkpoint-freq", str(checkpoint_freq), "--checkpoint-dir", str(folder)]
        # Sizes only: train.py checks the hashes when it resumes
        resumed_from = latest_checkpoint(folder, hashes=False)
        if resumed_from is not None:
            seconds_before = float(resumed_from.state()["seconds"])
    command = [*train_command(job, log_folder, threads, root), *checkpoint_arguments]
    start = time.monotonic()
    passed = () if lock is None else (lock,)
    with _children_lock:
        # Under the lock that forward_signal takes: a SIGTERM either comes before and no job starts, or reaches it
        if _stopping.is_set():
            raise JobStopped("not started: this run.py was stopped (SIGTERM)")
        child = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=root, pass_fds=passed
        )
        _children[child] = resumable
        if _stopping.is_set():
            # A SIGTERM handled in this thread between the check and the line above did not see this child
            child.send_signal(signal.SIGTERM)
    try:
        _, stderr = child.communicate()
    finally:
        with _children_lock:
            _children.pop(child, None)
    # 143: train.py wrote a checkpoint and exited; -SIGTERM: the signal came before its handler was installed or after
    # training ended
    stopped = child.returncode == 128 + signal.SIGTERM or (_stopping.is_set() and child.returncode == -signal.SIGTERM)
    if stopped and (resumable or _stopping.is_set()):
        checkpoint = latest_checkpoint(checkpoint_folder(job, checkpoints), hashes=False) if resumable else None  # type: ignore[arg-type]
        where = "no checkpoint: it starts again" if checkpoint is None else f"checkpoint at step {checkpoint.step}"
        raise JobStopped(f"stopped by SIGTERM, {where}: run the same command again to resume it")
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{stderr[-3000:]}")
    seconds = seconds_before + time.monotonic() - start
    (run_folder,) = log_folder.glob(f"{job.algo}/{job.env}_*")
    files = {
        "evaluations.npz": (run_folder / "evaluations.npz").read_bytes(),
        "config.yml": (run_folder / job.env / "config.yml").read_bytes(),
    }
    resumed_at: list[int] = []
    if resumable:
        assert checkpoints is not None
        # Written when training ended: the whole run's resumes and input-scale records
        final = latest_checkpoint(checkpoint_folder(job, checkpoints))
        assert final is not None and final.step >= job.steps, f"{job.folder}: no final checkpoint"
        resumed_at = final.resumed_at()
        if (final.path / HISTORY_INPUT_SCALE).is_file():
            files[HISTORY_INPUT_SCALE] = (final.path / HISTORY_INPUT_SCALE).read_bytes()
    returns = np.load(run_folder / "evaluations.npz")["results"].mean(axis=1)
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
        "resumed_at": resumed_at,
        "threads": threads,
        "commit": commit(root),
        "machine": machine(),
        "processor": processor(),
        "packages": packages(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if job.algo == "mvrl":
        # The evidence that clustering ran as scheduled: the count saved with the final model
        data, _, _ = load_from_zip_file(run_folder / f"{job.env}.zip", load_data=True, device="cpu")
        record["n_clusterings"] = int(data["_n_clusterings"])
    return JobResult(job, record, files)


RUNNING = ".running"
# Policy settings that did not exist when some runs were recorded, and what those runs had instead: the values of
# before the policy defaults were versioned, recorded once in sb3_mvrl.common.defaults
IMPLICIT_BEFORE: dict[str, Any] = defaults.policy_defaults_before(0)


def status(job: Job, results: Path) -> str:
    """
    :param job: the job
    :param results: the results root
    :return: ``todo``; ``done``; or ``differs`` when its ``run.json`` recorded other steps or settings than the job's
    """
    run_file = results / job.folder / "run.json"
    if not run_file.exists():
        return "todo"
    record = json.loads(run_file.read_text())
    recorded = record["hyperparams"]
    job_policy_kwargs = job.hyperparams.get("policy_kwargs", {})
    implicit = {key: value for key, value in IMPLICIT_BEFORE.items() if key in job_policy_kwargs}
    if implicit:
        # A record made before these settings existed had them at their value of then
        recorded = {**recorded, "policy_kwargs": {**implicit, **recorded.get("policy_kwargs", {})}}
    # Compared as JSON, the form the record was written in (tuples become lists)
    same = record["steps"] == job.steps and recorded == json.loads(json.dumps(job.hyperparams))
    return "done" if same else "differs"


# The claims this process holds: each ``.running`` file's path and its open, locked descriptor
_claims: dict[Path, int] = {}


def claim(job: Job, results: Path) -> bool:
    """
    Take a job for this process: create its ``.running`` file and hold an exclusive ``flock`` on it until
    :func:`release`. The kernel drops the lock when the process ends, however it ends, so a file left by a stopped
    process is taken over, and one held by a live process (another thread or ``run.py`` on this machine) never is.

    :param job: the job
    :param results: the results root
    :return: False when another live process holds the job, or has finished it meanwhile
    """
    out = results / job.folder
    lock = out / RUNNING
    for _ in range(10):
        try:
            out.mkdir(parents=True, exist_ok=True)
            descriptor = os.open(lock, os.O_CREAT | os.O_WRONLY)
        except FileNotFoundError:
            # A failed job's release, in this process or another, removed an empty folder above this one meanwhile
            continue
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            return False
        try:
            same_file = os.stat(lock).st_ino == os.fstat(descriptor).st_ino
        except FileNotFoundError:
            same_file = False
        if not same_file:
            # Its holder released it (unlinked, then unlocked) between this open and this lock: open the path again
            os.close(descriptor)
            continue
        # Who holds it, for a person looking at the folder; the lock, not this text, is what counts
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"{socket.gethostname()} {os.getpid()}\n".encode())
        _claims[lock] = descriptor
        try:
            finished = status(job, results) == "done"
        except BaseException:
            release(job, results)
            raise
        if finished:
            # Another sitting finished it since this one listed its jobs
            release(job, results)
            return False
        return True
    raise RuntimeError(f"could not claim {job.folder}: its folder or its .running file kept vanishing")


def release(job: Job, results: Path) -> None:
    """
    Give back a job that this process claimed (nothing happens for one it does not hold); the folders that its
    claim made and that stay empty (the job failed) go too.
    """
    out = results / job.folder
    descriptor = _claims.pop(out / RUNNING, None)
    if descriptor is None:
        return
    # Unlinked while still locked, so that a claim racing with this one sees another file and opens the path again
    (out / RUNNING).unlink(missing_ok=True)
    os.close(descriptor)
    # rmdir stops at the first folder that holds something
    with contextlib.suppress(OSError):
        while out != results:
            out.rmdir()
            out = out.parent


def write_result(result: JobResult, results: Path) -> None:
    """
    Write a job's results folder; ``run.json`` last, since it marks the job done.

    :param result: the finished job
    :param results: the results root
    """
    out = results / result.job.folder
    out.mkdir(parents=True, exist_ok=True)
    for name, content in result.files.items():
        (out / name).write_bytes(content)
    # Through a rename, so that a reader (a status check, report.py) never sees half a file
    partial = out / "run.json.partial"
    partial.write_text(json.dumps(result.record, indent=1) + "\n")
    partial.replace(out / "run.json")


def report(result: JobResult) -> None:
    """Print one line for a finished job."""
    record = result.record
    print(
        f"{result.job.folder}: final {record['final']:.1f}, last 5 {record['last5']:.1f}, {record['seconds']:.0f} s",
        flush=True,
    )


def finish(result: JobResult, results: Path, checkpoints: Path) -> None:
    """
    Write a finished job's results, then drop its checkpoints (hundreds of MB for a 1e6-step replay buffer), which
    only a stopped job needs.

    :param result: the finished job
    :param results: the results root
    :param checkpoints: the root of the checkpoint folders
    """
    write_result(result, results)
    folder = checkpoint_folder(result.job, checkpoints)
    shutil.rmtree(folder, ignore_errors=True)
    # And the folders above it that only held it (not the results folder, which holds the results)
    with contextlib.suppress(OSError):
        for parent in folder.parents:
            if parent == checkpoints:
                break
            parent.rmdir()


def run_local(
    jobs: list[Job],
    results: Path,
    logs: Path,
    n_jobs: int,
    threads: int,
    checkpoint_freq: int = 0,
    checkpoints: Path | None = None,
) -> int:
    """
    Run the jobs as subprocesses, ``n_jobs`` at a time, writing each result as it finishes.

    :param checkpoint_freq: steps between two checkpoints of a job (0: none)
    :param checkpoints: the root of the checkpoint folders (default: the results root)
    :return: the number of failed jobs
    """
    checkpoints = checkpoints or results

    def run_one(job: Job) -> bool:
        if _stopping.is_set():
            return True
        try:
            if not claim(job, results):
                print(f"{job.folder}: another run.py is running it or has run it, skipped", flush=True)
                return True
            lock = _claims.get(results / job.folder / RUNNING)
            result = run_job(job, logs, threads, checkpoint_freq=checkpoint_freq, checkpoints=checkpoints, lock=lock)
            finish(result, results, checkpoints)
        except JobStopped as stopped:
            # Not a failure: the job goes on from its checkpoint at the next run
            print(f"{job.folder}: {stopped}", flush=True)
            return True
        except Exception as error:
            # Any failure of one job is reported and counted; the other jobs go on
            print(f"{job.folder}: {error!r}", flush=True)
            return False
        finally:
            release(job, results)
        report(result)
        return True

    with ThreadPoolExecutor(max_workers=n_jobs) as pool:
        return list(pool.map(run_one, jobs)).count(False)


def run_ray(
    jobs: list[Job],
    results: Path,
    logs: Path,
    threads: int,
    address: str | None,
    n_cpus: int,
    checkpoint_freq: int = 0,
    checkpoints: Path | None = None,
) -> int:
    """
    Run the jobs as Ray tasks of ``threads`` CPUs each, and write each result here as it comes back.

    On a cluster (``address``) the checkout travels to the workers as Ray's ``working_dir``; each node needs the
    package's dependencies installed (``pip install -e ".[cluster]"``). A job's checkpoints must be where the worker
    that resumes it finds them: on a cluster, pass ``checkpoints`` on a filesystem that every node mounts at the same
    path.

    :param logs: the root of the RL Zoo log folders; on a cluster, relative to each worker's copy of the checkout
    :param address: a Ray cluster's address, or None for a local Ray instance
    :param n_cpus: jobs at a time on the local Ray instance, which gets ``n_cpus * threads`` CPUs (unused on a cluster)
    :param checkpoint_freq: steps between two checkpoints of a job (0: none)
    :param checkpoints: the root of the checkpoint folders (default: the results root)
    :return: the number of failed jobs
    """
    checkpoints = (checkpoints or results).resolve()
    import ray

    # Ray pickles a function of __main__ by value, with the globals it reads (a lock, an event: neither pickles); the
    # same function of the imported module goes by reference, and the workers import it
    import run as importable

    passed = {name: os.environ[name] for name in RAY_ENV_VARS if name in os.environ}
    # Workers import this module (and results_io) from the benchmarks folder: here, or in the checkout Ray unpacks
    if address is None:
        env_vars = {**passed, "PYTHONPATH": str(Path(__file__).resolve().parent)}
        ray.init(num_cpus=n_cpus * threads, runtime_env={"env_vars": env_vars})
    else:
        excludes = ["logs/", ".git/", ".venv/"]
        env_vars = {**passed, "PYTHONPATH": "benchmarks"}
        ray.init(address=address, runtime_env={"working_dir": str(ROOT), "excludes": excludes, "env_vars": env_vars})
    claimed: list[Job] = []
    try:
        for job in jobs:
            if claim(job, results):
                claimed.append(job)
            else:
                print(f"{job.folder}: another run.py is running it or has run it, skipped", flush=True)
        # Workers on a cluster have the checkout without its .git: the commit is this one's
        driver_commit = commit(ROOT)
        # On a cluster, workers run the checkout that Ray unpacked in their working directory
        task = ray.remote(num_cpus=threads)(importable.run_job)
        root = None if address is None else Path(".")
        pending = {task.remote(job, logs, threads, root, checkpoint_freq, checkpoints): job for job in claimed}
        failed = 0
        while pending:
            (done,), _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(done)
            try:
                result = ray.get(done)
                result.record["commit"] = driver_commit
                finish(result, results, checkpoints)
            except importable.JobStopped as stopped:
                # Not a failure (a preempted node): the job goes on from its checkpoint at the next run. Ray raises the
                # task's exception as a subclass of its class, here of the imported module's, whose text is the
                # worker's traceback: the message is the cause's
                print(f"{job.folder}: {getattr(stopped, 'cause', stopped)}", flush=True)
                continue
            except Exception as error:
                print(f"{job.folder}: {error!r}", flush=True)
                failed += 1
                continue
            finally:
                release(job, results)
            report(result)
        return failed
    finally:
        # The jobs that did not come back (an interrupt, a lost cluster) are given back too; the others already are
        for job in claimed:
            release(job, results)
        ray.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("suite", choices=SUITES)
    parser.add_argument("--jobs", type=int, default=2, help="jobs at a time (on this machine)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per job")
    parser.add_argument(
        "--only", nargs="+", default=[], help="run only jobs whose name (or algorithm) matches one of these shell patterns"
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[], help="run only these seeds")
    parser.add_argument("--envs", nargs="+", default=[], help="run only jobs whose env id matches one of these shell patterns")
    parser.add_argument("--dry-run", action="store_true", help="list the jobs and what is done")
    parser.add_argument(
        "--rerun-differing", action="store_true", help="run again the jobs whose run.json recorded other steps or settings"
    )
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--address", default=None, help="address of a Ray cluster (ray backend; default: a local Ray)")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument(
        "--logs",
        type=Path,
        default=None,
        help="root of the RL Zoo log folders (default: logs/benchmarks in this checkout; on a Ray cluster, in each worker's "
        "copy of it)",
    )
    parser.add_argument(
        "--checkpoint-freq",
        type=int,
        default=CHECKPOINT_FREQ,
        help="steps between two resumable checkpoints of a job (0: none); a job of at most this many steps writes none",
    )
    parser.add_argument(
        "--checkpoint-dir",
        type=Path,
        default=None,
        help="root of the jobs' checkpoint folders, <dir>/<job>/checkpoint (default: the results folder; with the ray "
        "backend on a cluster, a path that every node mounts)",
    )
    args = parser.parse_args()
    checkpoints = args.checkpoint_dir or args.results
    jobs = [
        job
        for job in suite_jobs(args.suite)
        if (not args.only or any(fnmatch.fnmatchcase(job.name or job.algo, pattern) for pattern in args.only))
        and (not args.seeds or job.seed in args.seeds)
        and (not args.envs or any(fnmatch.fnmatchcase(job.env, pattern) for pattern in args.envs))
    ]
    statuses = {job: status(job, args.results) for job in jobs}
    rerun = {"todo", "differs"} if args.rerun_differing else {"todo"}
    todo = [job for job in jobs if statuses[job] in rerun]
    if args.dry_run:
        for job in jobs:
            state = statuses[job]
            # Sizes only: a listing need not read every replay buffer through
            checkpoint = latest_checkpoint(checkpoint_folder(job, checkpoints), hashes=False) if state != "done" else None
            if checkpoint is not None:
                state = f"{state} (checkpoint at step {checkpoint.step})"
            print(f"{state}  {job.folder}  {job.steps} steps  {job.hyperparams or ''}")
        print(f"{list(statuses.values()).count('done')} of {len(jobs)} done")
        return
    differing = [job for job in jobs if statuses[job] == "differs" and job not in todo]
    if differing:
        print(
            f"{len(differing)} jobs have a run.json with other steps or settings than today's (see --dry-run): kept, "
            "not rerun; pass --rerun-differing to run them again",
            flush=True,
        )
    if args.backend == "ray":
        on_cluster = args.address is not None
        if on_cluster and args.checkpoint_dir is None and args.checkpoint_freq > 0:
            print(
                "warning: on a cluster, a job resumes only where its checkpoints are: pass --checkpoint-dir on a "
                "filesystem that every node mounts at the same path",
                flush=True,
            )
        # A relative folder is the worker's: the launching machine's absolute paths need not exist on a node
        logs = args.logs or (LOGS.relative_to(ROOT) if on_cluster else LOGS)
        failed = run_ray(todo, args.results, logs, args.threads, args.address, args.jobs, args.checkpoint_freq, checkpoints)
    else:
        # Passed on to the jobs: a stop (SIGTERM) then loses no work, and SIGUSR1 asks each job for a checkpoint now
        for number in (signal.SIGTERM, getattr(signal, "SIGUSR1", None)):
            if number is not None:
                signal.signal(number, forward_signal)
        logs = args.logs or LOGS
        failed = run_local(todo, args.results, logs, args.jobs, args.threads, args.checkpoint_freq, checkpoints)
    if failed:
        sys.exit(f"{failed} of {len(todo)} jobs failed")
    if _stopping.is_set():
        # Stopped, not finished: the status a process ended by SIGTERM has, for a scheduler or a wrapper
        sys.exit(128 + signal.SIGTERM)


if __name__ == "__main__":
    main()
