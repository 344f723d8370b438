"""The benchmark runner: its suites, the hyperparameters it passes to train.py, resuming, and the Ray backend."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import run  # noqa: E402


def test_hyperparams_arguments_merge_policy_kwargs():
    job = run.Job(
        "mvrl", "HalfCheetahNoVel-v5", 1, 100_000, hyperparams={"learning_rate": 1e-3, "policy_kwargs": {"history_gain": 0.1}}
    )
    arguments = run.hyperparams_arguments(job)
    assert arguments[0] == "--hyperparams"
    values = dict(argument.split(":", 1) for argument in arguments[1:])
    # The RL Zoo evaluates each value: the file's net_arch is kept, the override added
    assert eval(values["policy_kwargs"]) == {"net_arch": [400, 300], "history_gain": 0.1}
    assert eval(values["learning_rate"]) == 1e-3
    assert run.hyperparams_arguments(run.Job("td3", "HalfCheetahNoVel-v5", 1, 100_000)) == []


def test_suites():
    mujoco = run.suite_jobs("mujoco")
    assert {job.folder.parts[0] for job in mujoco} == {"mvrl", "td3", "sac", "td3_history", "oracle"}
    # The oracle is TD3 on the fully observed original, and MVRL runs there too (the no-regret check)
    assert {job.env for job in mujoco if job.name == "oracle"} == {"HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"}
    assert {job.env for job in mujoco if job.algo == "mvrl"} >= {"HalfCheetah-v5", "HalfCheetahNoVel-v5"}
    for suite in ("quick", "mujoco", "ablation"):
        for job in run.suite_jobs(suite):
            assert job.seed in range(1, 6), "the reported suites run seeds 1 to 5 only"
            if job.algo == "mvrl":
                # At least 5 clusterings in every MVRL run (cluster_freq from the job, else from mvrl.yml)
                cluster_freq = job.hyperparams.get("cluster_freq", run.file_entry("mvrl", job.env).get("cluster_freq"))
                assert job.steps // cluster_freq >= 5, job
    assert all(job.seed >= 10 for job in run.suite_jobs("tuning")), "tuning never uses the reported seeds"
    # The ablation's default is the quick and mujoco suites' own MVRL run, not a copy of it
    ablation_defaults = {job.folder for job in run.suite_jobs("ablation") if job.suite is None}
    assert ablation_defaults <= {job.folder for job in run.suite_jobs("quick") + mujoco}
    for suite in run.SUITES:
        folders = [job.folder for job in run.suite_jobs(suite)]
        assert len(folders) == len(set(folders)), f"two jobs of {suite} would share a results folder"
    assert run.oracle_env("Walker2dFlicker-v5") == "Walker2d-v5"


def test_dry_run_lists_what_is_done(tmp_path: Path):
    done = tmp_path / "smoke" / "td3" / "Pendulum-v1_1"
    done.mkdir(parents=True)
    (done / "run.json").write_text("{}")
    output = subprocess.run(
        [sys.executable, str(BENCHMARKS / "run.py"), "smoke", "--dry-run", "--results", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "done  smoke/td3/Pendulum-v1_1" in output and "todo  smoke/mvrl/Pendulum-v1_1" in output
    assert "1 of 2 done" in output


def test_ray_backend_runs_a_suite(tmp_path: Path):
    pytest.importorskip("ray")
    jobs = run.suite_jobs("smoke")
    failed = run.run_ray(jobs, tmp_path / "results", tmp_path / "logs", threads=1, address=None, n_cpus=2)
    assert failed == 0
    for job in jobs:
        folder = tmp_path / "results" / job.folder
        record = json.loads((folder / "run.json").read_text())
        evaluations = np.load(folder / "evaluations.npz")
        assert list(evaluations["timesteps"]) == [200, 400] and evaluations["results"].shape == (2, 10)
        assert record["final"] == pytest.approx(evaluations["results"][-1].mean())
        assert (record["algo"], record["seed"], record["steps"], record["threads"]) == (job.algo, 1, 400, 1)
        config = dict(yaml.load((folder / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
        assert config["learning_starts"] == 100 and config["buffer_size"] == 1_000
