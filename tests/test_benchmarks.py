"""The benchmark runner: its suites, the hyperparameters it passes to train.py, resuming, and the Ray backend."""

import argparse
import ast
import inspect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3 import TD3

from sb3_mvrl import MVRL
from sb3_mvrl.mvrl.policies import MultiViewPolicy

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import results_io  # noqa: E402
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
    assert {job.folder.parts[0] for job in mujoco} == {
        "mvrl",
        "mvrl_clustering",
        "mvsac",
        "td3",
        "sac",
        "td3_history",
        "oracle",
    }
    # MVSAC's no-regret check is against SAC, on HalfCheetah-v5
    assert {job.env for job in mujoco if job.algo in ("mvsac", "sac") and job.env == run.base_env_id(job.env)} == {
        "HalfCheetah-v5"
    }
    # The oracle is TD3 on the fully observed original, and MVRL runs there too (the no-regret check)
    assert {job.env for job in mujoco if job.name == "oracle"} == {"HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"}
    assert {job.env for job in mujoco if job.algo == "mvrl"} >= {"HalfCheetah-v5", "HalfCheetahNoVel-v5"}
    # The default MVRL is what a user runs: no overrides
    assert all(not job.hyperparams for job in mujoco + run.suite_jobs("quick") if job.name == "")
    defaults = inspect.signature(MVRL).parameters
    for suite in ("quick", "mujoco", "ablation", "full"):
        clustering = set()
        for job in run.suite_jobs(suite):
            assert job.seed in range(1, 6), "the reported suites run seeds 1 to 5 only"
            if job.algo != "mvrl":
                continue
            # The job's setting, else mvrl.yml's, else MVRL's default
            entry = {**run.file_entry("mvrl", job.env), **job.hyperparams}
            ratio = entry.get("cluster_sample_ratio", defaults["cluster_sample_ratio"].default)
            if ratio > 0:
                # At least 5 clusterings in every MVRL run with clustering on
                assert job.steps // entry.get("cluster_freq", defaults["cluster_freq"].default) >= 5, job
                clustering.add(job.env)
            else:
                assert job.name != "mvrl_clustering", job
        # Every partially observed task of the suite has MVRL with clustering on
        assert clustering == {job.env for job in run.suite_jobs(suite) if job.env != run.base_env_id(job.env)}, suite
    assert all(job.seed >= 10 for job in run.suite_jobs("tuning")), "tuning never uses the reported seeds"
    # The ablation's default is the quick and mujoco suites' own MVRL run, not a copy of it
    ablation_defaults = {job.folder for job in run.suite_jobs("ablation") if job.suite is None}
    assert ablation_defaults <= {job.folder for job in run.suite_jobs("quick") + mujoco}
    for suite in run.SUITES:
        folders = [job.folder for job in run.suite_jobs(suite)]
        assert len(folders) == len(set(folders)), f"two jobs of {suite} would share a results folder"
    assert run.base_env_id("Walker2dFlicker-v5") == "Walker2d-v5"


def test_dry_run_lists_what_is_done(tmp_path: Path):
    td3, mvrl, _ = run.suite_jobs("smoke")
    for job, steps in ((td3, td3.steps), (mvrl, 2 * mvrl.steps)):
        (tmp_path / job.folder).mkdir(parents=True)
        record = {"steps": steps, "hyperparams": job.hyperparams}
        (tmp_path / job.folder / "run.json").write_text(json.dumps(record))
    output = subprocess.run(
        [sys.executable, str(BENCHMARKS / "run.py"), "smoke", "--dry-run", "--results", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    # A record of other steps (or settings) than the job's today is not counted as done
    assert "done  smoke/td3/Pendulum-v1_1" in output and "differs  smoke/mvrl/Pendulum-v1_1" in output
    assert "todo  smoke/mvrl_clustering/Pendulum-v1_1" in output and "1 of 3 done" in output

    # --only, --envs and --seeds together pick one job of a suite
    command = [sys.executable, str(BENCHMARKS / "run.py"), "mujoco", "--dry-run", "--results", str(tmp_path)]
    filters = ["--only", "td3", "--envs", "HalfCheetah*", "--seeds", "2"]
    output = subprocess.run(command + filters, capture_output=True, text=True, check=True).stdout
    assert output.splitlines() == ["todo  td3/HalfCheetahNoVel-v5_2  100000 steps  ", "0 of 1 done"]


def test_tuning_variants_keep_their_settings_whatever_the_file_sets():
    # mvrl.yml turns history_unit_scale on for HalfCheetah-v5 and the class default is on: a tuning variant names the
    # input it ran with, and no file or default changes it
    for job in run.suite_jobs("tuning"):
        if job.algo not in ("mvrl", "mvsac"):
            continue
        arguments = run.hyperparams_arguments(job)
        policy_kwargs = ast.literal_eval(next(a for a in arguments if a.startswith("policy_kwargs:")).split(":", 1)[1])
        # The n-step variants are at the class defaults, whose input is the fixed scale
        fixed = job.name.endswith("fixed_scale") or job.name.startswith("pendulum_nstep")
        assert policy_kwargs["history_unit_scale"] is (fixed or job.name.endswith("unit_scale")), job.name
        # The fixed scale names its bound and its mode; every other variant leaves them at the running unit scale's
        assert policy_kwargs.get("history_scale_fixed", False) is fixed, job.name
        assert policy_kwargs.get("history_scale_bound", 1.0) == (2.0 if fixed else 1.0), job.name
        if job.env == "HalfCheetah-v5" and job.seed == 100:
            # Each variant builds with what it is given (symlog and unit scale together would raise)
            env = gym.make(job.env)
            MultiViewPolicy(env.observation_space, env.action_space, lambda _: 1e-3, **policy_kwargs)
            env.close()


def test_a_record_from_before_a_setting_existed_matches_its_value_of_then(tmp_path: Path):
    job = next(job for job in run.suite_jobs("tuning") if job.name == "cheetah_v0")
    assert job.hyperparams["policy_kwargs"]["history_unit_scale"] is False
    (tmp_path / job.folder).mkdir(parents=True)
    old = {**job.hyperparams, "policy_kwargs": {"history_gain": 1.0}}
    for recorded, expected in ((old, "done"), ({**old, "policy_kwargs": {"history_gain": 0.1}}, "differs")):
        (tmp_path / job.folder / "run.json").write_text(json.dumps({"steps": job.steps, "hyperparams": recorded}))
        assert run.status(job, tmp_path) == expected
    # A job that does not name the setting follows the default: a record without it is not changed into one with it
    ablation = next(job for job in run.suite_jobs("ablation") if job.name == "mvrl_no_future")
    assert "history_unit_scale" not in ablation.hyperparams["policy_kwargs"]
    (tmp_path / ablation.folder).mkdir(parents=True)
    record = {"steps": ablation.steps, "hyperparams": ablation.hyperparams}
    (tmp_path / ablation.folder / "run.json").write_text(json.dumps(record))
    assert run.status(ablation, tmp_path) == "done"


def test_a_job_is_claimed_by_one_process_at_a_time(tmp_path: Path):
    job = run.suite_jobs("smoke")[0]
    assert run.claim(job, tmp_path)
    # This process holds it: a second claim (another run.py on the same results) is refused, and run_local skips it
    assert not run.claim(job, tmp_path)
    assert run.run_local([job], tmp_path, tmp_path / "logs", n_jobs=1, threads=1) == 0
    assert not (tmp_path / job.folder / "run.json").exists() and not (tmp_path / "logs").exists()
    run.release(job, tmp_path)
    assert not (tmp_path / job.folder).exists()
    # A claim left by a process that has ended is taken over
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / job.folder).mkdir(parents=True)
    (tmp_path / job.folder / run.RUNNING).write_text(f"{run.socket.gethostname()} {ended.stdout.strip()}\n")
    assert run.claim(job, tmp_path)
    run.release(job, tmp_path)
    # A job that another sitting finished after this one listed it is not run again
    (tmp_path / job.folder).mkdir(parents=True)
    (tmp_path / job.folder / "run.json").write_text(json.dumps({"steps": job.steps, "hyperparams": job.hyperparams}))
    assert not run.claim(job, tmp_path) and not (tmp_path / job.folder / run.RUNNING).exists()


# A process that holds a .running file's lock until its stdin closes, as a live run.py does
HOLD_LOCK = "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_CREAT | os.O_WRONLY); fcntl.flock(fd, fcntl.LOCK_EX); "
HOLD_LOCK += "print('locked', flush=True); sys.stdin.read()"


def test_a_claim_held_by_another_process_is_refused_and_left_alone(tmp_path: Path):
    job = run.suite_jobs("smoke")[0]
    lock = tmp_path / job.folder / run.RUNNING
    lock.parent.mkdir(parents=True)
    # Another run.py holds the job: it keeps the .running file locked until its stdin closes
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(lock)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline() == "locked\n"
        assert not run.claim(job, tmp_path)
        # This process does not hold it, so giving it back does nothing
        run.release(job, tmp_path)
        assert lock.exists()
        assert not run.claim(job, tmp_path)
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    # Its holder has ended: the job is taken over, and written down as this process's
    assert run.claim(job, tmp_path)
    assert lock.read_text() == f"{run.socket.gethostname()} {run.os.getpid()}\n"
    run.release(job, tmp_path)
    assert not (tmp_path / "smoke").exists()
    # An empty file (its writer stopped before writing who it was) is taken over too
    lock.parent.mkdir(parents=True)
    lock.touch()
    assert run.claim(job, tmp_path)
    run.release(job, tmp_path)


def test_a_claim_survives_a_release_that_removes_its_folders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    job = run.suite_jobs("smoke")[0]
    real_mkdir = os.mkdir
    removed = []

    def mkdir_beside_a_release(path, *args, **kwargs):
        real_mkdir(path, *args, **kwargs)
        if not removed and Path(path) != tmp_path / job.folder:
            # Another job's release removes this folder, empty, right after it is made: the next mkdir in it fails
            removed.append(Path(path))
            os.rmdir(path)

    monkeypatch.setattr(os, "mkdir", mkdir_beside_a_release)
    assert run.claim(job, tmp_path)
    assert removed == [tmp_path / "smoke"]
    assert (tmp_path / job.folder / run.RUNNING).exists()
    run.release(job, tmp_path)


def test_a_claim_racing_with_a_release_locks_the_file_in_place(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    job = run.suite_jobs("smoke")[0]
    lock = tmp_path / job.folder / run.RUNNING
    real_flock = run.fcntl.flock
    locked = []

    def flock_after_a_release(descriptor: int, operation: int) -> None:
        if not locked:
            # The holder gives the job back between this claim's open and its lock: the opened file is gone
            lock.unlink()
        locked.append(os.fstat(descriptor).st_ino)
        real_flock(descriptor, operation)

    monkeypatch.setattr(run.fcntl, "flock", flock_after_a_release)
    assert run.claim(job, tmp_path)
    # The first lock was on the unlinked file; the claim opened the path again and holds the file that is there
    assert len(locked) == 2 and locked[1] == lock.stat().st_ino
    run.release(job, tmp_path)
    assert not lock.exists()


def test_a_claim_that_fails_is_given_back_and_counted(tmp_path: Path):
    job = run.suite_jobs("smoke")[0]
    (tmp_path / job.folder).mkdir(parents=True)
    (tmp_path / job.folder / "run.json").write_text('{"steps": 4')
    with pytest.raises(json.JSONDecodeError):
        run.claim(job, tmp_path)
    assert not (tmp_path / job.folder / run.RUNNING).exists()
    # run_local reports it as a failed job instead of stopping
    assert run.run_local([job], tmp_path, tmp_path / "logs", n_jobs=1, threads=1) == 1
    assert not (tmp_path / job.folder / run.RUNNING).exists()


def test_run_local_counts_any_failure_and_gives_the_job_back(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    def broken(job: run.Job, logs: Path, threads: int = 1, root: Path | None = None) -> run.JobResult:
        raise KeyError("_n_clusterings")

    monkeypatch.setattr(run, "run_job", broken)
    jobs = run.suite_jobs("smoke")
    assert run.run_local(jobs, tmp_path, tmp_path / "logs", n_jobs=2, threads=1) == len(jobs)
    assert not any(tmp_path.iterdir())


def test_library_versions_are_read_from_the_installed_distributions(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(results_io, "PACKAGES", ("torch", "numpy", "no-such-distribution"))
    assert results_io.packages() == {"torch": th.__version__, "numpy": np.__version__, "no-such-distribution": "absent"}


def test_the_processor_is_named_with_what_its_arithmetic_depends_on(tmp_path: Path):
    torch_isa = f"torch {th.backends.cpu.get_cpu_capability()}"
    entry = "processor\t: {}\nvendor_id\t: GenuineX\ncpu family\t: 6\nmodel\t\t: 143\nmodel name\t: Some CPU {}\n"
    entry += "stepping\t: 8\nflags\t\t: fpu sse2 {}\n\n"
    (tmp_path / "with").write_text(entry.format(0, "A", "avx2 avx512f") + entry.format(1, "B", ""))
    (tmp_path / "without").write_text(entry.format(0, "A", "avx2 avx512bw"))
    assert results_io.processor(tmp_path / "with") == f"Some CPU A (GenuineX/6/143/8), avx512f, {torch_isa}"
    assert results_io.processor(tmp_path / "without") == f"Some CPU A (GenuineX/6/143/8), no avx512f, {torch_isa}"
    assert results_io.processor(tmp_path / "absent").endswith(f", avx512f unknown, {torch_isa}")


def test_ray_backend_runs_a_suite(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    pytest.importorskip("ray")
    jobs = run.suite_jobs("smoke")
    # The commit before the runs: what the records must hold, whatever happens to the checkout meanwhile
    driver_commit = run.commit(run.ROOT)
    # The hyperparameter files that the launching machine names reach the workers' train.py: a copy here, whose one
    # change (tau) the configs below show
    files = tmp_path / "hyperparams"
    shutil.copytree(run.ROOT / "hyperparams", files)
    for algo in ("td3", "mvrl"):
        entries = yaml.safe_load((files / f"{algo}.yml").read_text())
        entries["Pendulum-v1"]["tau"] = 0.03
        (files / f"{algo}.yml").write_text(yaml.safe_dump(entries))
    monkeypatch.setenv(run.HYPERPARAMS_ENV_VAR, str(files))
    # Through the command line, as a user runs it: there run_job is a function of __main__, which Ray cannot pickle
    command = [sys.executable, str(BENCHMARKS / "run.py"), "smoke", "--backend", "ray", "--jobs", "2"]
    command += ["--results", str(tmp_path / "results"), "--logs", str(tmp_path / "logs")]
    subprocess.run(command, capture_output=True, text=True, check=True, timeout=600)
    for job in jobs:
        folder = tmp_path / "results" / job.folder
        record = json.loads((folder / "run.json").read_text())
        evaluations = np.load(folder / "evaluations.npz")
        assert list(evaluations["timesteps"]) == [200, 400] and evaluations["results"].shape == (2, 10)
        assert record["final"] == pytest.approx(evaluations["results"][-1].mean())
        assert (record["algo"], record["seed"], record["steps"], record["threads"]) == (job.algo, 1, 400, 1)
        # The commit is the driver's (a cluster's workers have no .git), and the job's claim is given back
        assert record["commit"] == driver_commit and not (folder / run.RUNNING).exists()
        # What else the numbers depend on: the processor and the libraries (a local Ray's workers are this machine)
        assert record["processor"] == results_io.processor() and record["packages"] == results_io.packages()
        assert record["packages"]["torch"] == th.__version__
        # MVRL's record says how often it clustered: never by default, every 40 steps with clustering on
        assert record.get("n_clusterings") == {"td3": None, "mvrl": 0, "mvrl_clustering": 10}[job.name or job.algo]
        config = dict(yaml.load((folder / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
        assert config["learning_starts"] == 100 and config["buffer_size"] == 1_000 and config["tau"] == 0.03


def fake_run(
    results: Path, folder: str, env: str, seed: int, returns: list[float], steps: int = 20_000, name: str = ""
) -> None:
    """A results folder as run.py writes it, with made-up evaluations."""
    out = results / folder / f"{env}_{seed}"
    out.mkdir(parents=True)
    timesteps = np.arange(1, len(returns) + 1) * steps // len(returns)
    np.savez(out / "evaluations.npz", timesteps=timesteps, results=np.repeat(np.array(returns)[:, None], 10, axis=1))
    record = {"algo": folder.split("/")[-1], "name": name or folder.split("/")[-1], "env": env, "seed": seed, "steps": steps}
    record.update(
        hyperparams={}, seconds=40.0, threads=1, commit="abc1234", machine="x86_64 test", date="2026-12-13T00:00:00+00:00"
    )
    (out / "run.json").write_text(json.dumps(record))


def test_report_pages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import report

    # Fewer bootstrap replications than the page's: the intervals checked here are points, whatever their number
    monkeypatch.setattr(report, "BOOTSTRAP_REPS", 100)

    results, docs = tmp_path / "results", tmp_path / "docs"
    docs.mkdir()
    for seed in range(1, 6):
        fake_run(results, "mvrl", "HalfCheetahNoVel-v5", seed, [0.0] * 5 + [100.0 * seed])
        fake_run(results, "td3", "HalfCheetahNoVel-v5", seed, [0.0] * 5 + [10.0 * seed])
        fake_run(results, "oracle", "HalfCheetah-v5", seed, [0.0] * 5 + [1000.0])
        fake_run(results, "mvrl", "HalfCheetah-v5", seed, [0.0] * 5 + [900.0])
        fake_run(results, "mvrl_clustering", "HalfCheetahNoVel-v5", seed, [0.0] * 5 + [200.0])
        fake_run(results, "ablation/mvrl_no_future", "HalfCheetahNoVel-v5", seed, [50.0] * 6, name="mvrl_no_future")
    fake_run(results, "sac", "HalfCheetahNoVel-v5", 1, [0.0] * 5 + [5.0])
    page = report.benchmarks_page(results, docs)
    # Final means 300 and 30, sample std across seeds 158.1 and 15.8; last 5: mean of evaluations 2 to 6; 2 s per 1k steps
    assert "| mvrl | 1, 2, 3, 4, 5 | 300.0 ± 158.1 | 60.0 ± 31.6 | 2.0 | 0.30 |" in page
    assert "| td3 | 1, 2, 3, 4, 5 | 30.0 ± 15.8 | 6.0 ± 3.2 | 2.0 | 0.03 |" in page
    # One seed has no spread to give
    assert "| sac | 1 | 5.0 | 1.0 | 2.0 | 0.01 |" in page
    # The oracle of the task; the original is no task of its own but has the no-regret table
    assert "| oracle | 1, 2, 3, 4, 5 | 1000.0 ± 0.0 |" in page
    assert "\n#### HalfCheetah-v5, 20,000 steps\n" in page and "\n### HalfCheetah-v5," not in page
    assert "| mvrl | 1, 2, 3, 4, 5 | 900.0 ± 0.0 | 180.0 ± 0.0 | 2.0 | 0.90 |" in page
    # The ablation table: the default, clustering on, then the variants and the oracle, with their shares of it
    ablation = page.split("## Ablations")[1]
    assert ablation.index("| mvrl | 1") < ablation.index("| mvrl_clustering | 1") < ablation.index("| mvrl_no_future |")
    assert "| mvrl_no_future | 1, 2, 3, 4, 5 | 50.0 ± 0.0 | 50.0 ± 0.0 | 2.0 | 0.05 |" in ablation
    assert ablation.index("| mvrl_no_future |") < ablation.index("| oracle | 1, 2, 3, 4, 5 | 1000.0 ± 0.0 |")
    # and its own rliable rows and plot: MVRL's finals (100 to 500) are all above the variant's 50
    assert "| mvrl_no_future | 50.0 [50.0, 50.0] | 1.00 [1.00, 1.00] |" in ablation
    assert "![HalfCheetahNoVel-v5: ablations](benchmarks_ablation_HalfCheetahNoVel-v5.png)" in ablation
    assert (docs / "benchmarks_ablation_HalfCheetahNoVel-v5.png").stat().st_size > 1000
    assert "| mvrl_clustering | 1, 2, 3, 4, 5 | 200.0 ± 0.0 | 40.0 ± 0.0 | 2.0 | 0.20 |" in page
    # rliable with 5 seeds: IQM, and MVRL's probability of improvement (over mvrl_clustering's 200: 0, 1/2, 1, 1, 1)
    rliable = page.split("P(MVRL > algorithm)")[1]
    assert "| td3 | 30.0 [" in rliable and "| 1.00 [1.00, 1.00] |" in rliable.split("| td3 |")[1].splitlines()[0]
    assert "| mvrl_clustering | 200.0 [200.0, 200.0] | 0.70 [" in rliable and "| sac |" not in rliable
    # The bootstrap intervals too are a function of the results files alone
    np.random.seed(1)
    assert report.benchmarks_page(results, docs) == page
    assert "- torch threads per run: 1" in page and "- commits: abc1234" in page
    assert (docs / "benchmarks_HalfCheetahNoVel-v5.png").stat().st_size > 1000
    assert not (docs / "benchmarks_HalfCheetah-v5.png").exists()
    # A task without an oracle run has no share column, rather than an empty one
    fake_run(results, "td3", "PendulumNoVel-v1", 1, [-900.0, -300.0])
    pendulum = report.benchmarks_page(results, docs).split("### PendulumNoVel-v1")[1].split("###")[0]
    assert "| algorithm | seeds | final, mean ± std | mean of the last 5 evaluations | s per 1k steps |\n" in pendulum
    assert "|---|---|---|---|---|\n| td3 | 1 | -300.0 | -600.0 | 2.0 |\n" in pendulum


def test_tuning_table_replaces_only_between_markers(tmp_path: Path):
    import report

    results = tmp_path / "results"
    fake_run(results, "tuning/v0", "PendulumNoVel-v1", 10, [-900.0, -300.0], name="v0")
    fake_run(results, "tuning/v0", "PendulumNoVel-v1", 11, [-800.0, -200.0], name="v0")
    fake_run(results, "tuning/new", "PendulumNoVel-v1", 10, [-500.0, -150.0], name="new")
    fake_run(results, "tuning/third", "PendulumNoVel-v1", 10, [-500.0, -280.0], name="third")
    # An MVSAC variant (algo mvsac) on another seed: a table of its own, which leaves MVRL's common seed as it is
    fake_run(results, "tuning/mvsac", "PendulumNoVel-v1", 12, [-600.0, -170.0], name="sac_variant")
    design = tmp_path / "design.md"
    design.write_text("before\n<!-- tuning:begin -->\nold\n<!-- tuning:end -->\nafter\n")
    report.replace_between(design, "tuning", report.tuning_table(results))
    text = design.read_text()
    assert text.startswith("before\n<!-- tuning:begin -->\n") and text.endswith("<!-- tuning:end -->\nafter\n")
    assert "old" not in text
    # Best final mean over the seeds every variant has first: v0's own mean (-250) is above third's, its seed 10 not
    assert "ranked by the final return over the seeds every variant has (10):" in text
    assert text.index("| new |") < text.index("| third |") < text.index("| v0 |")
    assert "| v0 | `{}` | abc1234 | 10: -300, 11: -200 | -300 | -250 | -550 |" in text
    heading = "PendulumNoVel-v1, MVSAC, 20,000 steps, ranked by the final return over the seeds every variant has (12):"
    mvsac = text.split(heading)
    assert len(mvsac) == 2 and "| sac_variant |" in mvsac[1] and "| sac_variant |" not in mvsac[0]
    # Variants that share no seed are each ranked on their own
    fake_run(results, "tuning/v0", "HopperNoVel-v5", 100, [0.0, 300.0], name="v0")
    fake_run(results, "tuning/new", "HopperNoVel-v5", 101, [0.0, 500.0], name="new")
    table = report.tuning_table(results).split("HopperNoVel-v5")[1]
    assert "ranked by the final return over each variant's own seeds (no seed is common to all):" in table
    assert table.index("| new |") < table.index("| v0 |") and "| v0 | `{}` | abc1234 | 100: 300 | 300 | 300 |" in table


@pytest.mark.parametrize("page, marker", [("benchmarks.md", "report"), ("design.md", "tuning")])
def test_generated_sections_have_their_markers(page: str, marker: str):
    # report.py writes between them and refuses a page without them
    text = (BENCHMARKS.parent / "docs" / page).read_text()
    assert text.count(f"<!-- {marker}:begin -->") == 1 and text.count(f"<!-- {marker}:end -->") == 1
    assert text.index(f"<!-- {marker}:begin -->") < text.index(f"<!-- {marker}:end -->")


def test_mujoco_dry_run_lists_seeds_4_and_5(tmp_path: Path):
    command = [sys.executable, str(BENCHMARKS / "run.py"), "mujoco", "--dry-run", "--results", str(tmp_path)]
    output = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    for folder in (
        "td3/HalfCheetahNoVel-v5_4",
        "oracle/Hopper-v5_5",
        "mvrl/Walker2d-v5_5",
        "mvrl_clustering/HopperNoVel-v5_4",
        "mvsac/Walker2dFlicker-v5_5",
        "sac/HalfCheetah-v5_4",
    ):
        assert f"todo  {folder}  100000 steps" in output
    # Six algorithms on the three tasks, the oracle and MVRL on their three originals, MVSAC and SAC on HalfCheetah-v5,
    # on seeds 1 to 5
    assert output.splitlines()[-1] == f"0 of {5 * (3 * 6 + 3 + 3 + 2)} done"


# Final returns of the synthetic aggregate: MVRL's normalised scores are 0.1 to 1.5 in steps of 0.1 (5 seeds x 3 tasks)
ORACLE_FINALS = {
    "HalfCheetah-v5": [1000.0] * 5,
    "Hopper-v5": [1500.0, 1750.0, 2000.0, 2250.0, 2500.0],
    "Walker2d-v5": [500.0] * 5,
}
MVRL_FINALS = {
    "HalfCheetahNoVel-v5": [100.0, 200.0, 300.0, 400.0, 500.0],
    "HopperNoVel-v5": [1200.0, 1400.0, 1600.0, 1800.0, 2000.0],
    "Walker2dFlicker-v5": [550.0, 600.0, 650.0, 700.0, 750.0],
}


def aggregate_results(results: Path, mvrl_seeds: int = 5) -> None:
    """The partially observed tasks and their originals at 1e5 steps, four evaluations each, with known finals."""
    for env, finals in ORACLE_FINALS.items():
        for seed, final in enumerate(finals, 1):
            # The oracle's curve crosses half its mean (1000: 500, Hopper-v5: 1000, Walker2d-v5: 250) at 50k steps
            fake_run(results, "oracle", env, seed, [0.0, 0.6 * final, 0.8 * final, final], steps=100_000)
            # MVRL on the originals: 0.9 of each oracle run, so P(MVRL > oracle) is that of 0.9 x against x
            fake_run(results, "mvrl", env, seed, [0.0, 0.0, 0.0, 0.9 * final], steps=100_000)
    for env, finals in MVRL_FINALS.items():
        for seed, final in enumerate(finals[:mvrl_seeds], 1):
            # MVRL's curves: half their final at 50k steps, the final from 75k on
            fake_run(results, "mvrl", env, seed, [0.0, final / 2, final, final], steps=100_000)
            # TD3: a quarter of the oracle's mean on HalfCheetahNoVel-v5, a tenth on the others, from 25k steps on
            td3 = {"HalfCheetahNoVel-v5": 250.0, "HopperNoVel-v5": 200.0, "Walker2dFlicker-v5": 50.0}[env]
            fake_run(results, "td3", env, seed, [td3] * 4, steps=100_000)
    for seed in range(1, 4):
        # SAC has 3 seeds on one task only: left out of the aggregate, and in the sample-efficiency table
        fake_run(results, "sac", "HalfCheetahNoVel-v5", seed, [0.0, 0.0, 600.0, 0.0], steps=100_000)
        # MVSAC beside SAC on HalfCheetah-v5 alone: in that task's table, out of the aggregate across the originals
        fake_run(results, "mvsac", "HalfCheetah-v5", seed, [0.0, 0.0, 0.0, 850.0 + 50.0 * seed], steps=100_000)
        fake_run(results, "sac", "HalfCheetah-v5", seed, [0.0, 0.0, 0.0, 1000.0], steps=100_000)


def test_aggregate_scores_iqm_and_steps_to_share(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import report

    # Fewer bootstrap replications than the page's: the estimates checked here do not depend on them
    monkeypatch.setattr(report, "BOOTSTRAP_REPS", 100)

    results = tmp_path / "results"
    aggregate_results(results)
    groups = report.by_task(report.load_runs(results))
    tasks = {
        env: {**groups[(env, 100_000)], "oracle": groups[(report.base_env_id(env), 100_000)]["oracle"]}
        for env in report.PARTIAL_TASKS
    }
    scores, left_out = report.aggregate_scores(tasks)
    # Divided by the oracle's mean final return on the original: 1000, 2000 and 500
    np.testing.assert_allclose(scores["mvrl"], np.arange(1, 16).reshape(3, 5).T / 10)
    np.testing.assert_allclose(scores["td3"], np.tile([0.25, 0.1, 0.1], (5, 1)))
    np.testing.assert_allclose(scores["oracle"][:, 1], [0.75, 0.875, 1.0, 1.125, 1.25])
    assert left_out == {"sac": "3 of 5 seeds on HalfCheetahNoVel-v5, no run on HopperNoVel-v5, no run on Walker2dFlicker-v5"}
    estimates, improvement = report.aggregate_estimates(scores)
    # The IQM of 0.1 ... 1.5 is the mean of the middle 9 (0.4 ... 1.2): 0.8, as the mean; the optimality gap is
    # 1 - mean(min(score, 1)) = 1 - (5.5 + 5 x 1) / 15 = 0.3. The oracle's scores have mean 1 on every task
    assert estimates["mvrl"]["IQM"][0] == pytest.approx(0.8)
    assert estimates["mvrl"]["mean"][0] == pytest.approx(0.8)
    assert estimates["mvrl"]["optimality gap"][0] == pytest.approx(0.3)
    assert estimates["oracle"]["mean"][0] == pytest.approx(1.0)
    # TD3's 15 scores: ten of 0.1 and five of 0.25, whose middle 9 are seven of 0.1 and two of 0.25
    assert estimates["td3"]["IQM"][0] == pytest.approx((7 * 0.1 + 2 * 0.25) / 9)
    assert estimates["td3"]["optimality gap"][0] == pytest.approx(0.85)
    # TD3's runs are all equal, so its intervals are a point
    assert estimates["td3"]["mean"] == pytest.approx((0.15, 0.15, 0.15))
    low, high = estimates["mvrl"]["IQM"][1:]
    assert low < 0.8 < high
    # P(MVRL > TD3): 3 of 5 MVRL runs above 0.25 on HalfCheetahNoVel-v5, all of them on the other two: (0.6 + 1 + 1) / 3
    assert improvement["td3"][0] == pytest.approx(13 / 15)
    assert set(improvement) == {"td3", "oracle"}

    # The first evaluation at or above a return; none is inf
    run = tasks["HopperNoVel-v5"]["mvrl"][0]
    assert list(run.timesteps) == [25_000, 50_000, 75_000, 100_000] and list(run.returns) == [0.0, 600.0, 1200.0, 1200.0]
    assert report.first_step_at(run, 600.0) == 50_000 and report.first_step_at(run, 600.1) == 75_000
    assert report.first_step_at(run, 1200.1) == float("inf")
    # Half the oracle's mean on HopperNoVel-v5 is 1000: MVRL's seeds 1 to 4 (finals 1200 ... 1800) reach it at 75k, seed
    # 5 (final 2000) at 50k, so the median is 75k; on HalfCheetahNoVel-v5 (500) only seed 5 gets there, at 75k
    assert report.steps_to_share(tasks["HopperNoVel-v5"]["mvrl"], 1000.0) == (75_000, 5, 0)
    assert report.steps_to_share(tasks["HalfCheetahNoVel-v5"]["mvrl"], 500.0) == (float("inf"), 1, 0)
    # TD3 is at a quarter of the oracle from its first evaluation on: an eighth is reached there
    assert report.steps_to_share(tasks["HalfCheetahNoVel-v5"]["td3"], 125.0) == (25_000, 5, 5)
    # An even number of seeds: the median between the middle two, inf when either never reaches it
    assert report.steps_to_share(tasks["HopperNoVel-v5"]["mvrl"][3:], 1000.0) == (62_500, 2, 0)
    assert report.steps_to_share(tasks["HalfCheetahNoVel-v5"]["mvrl"][3:], 500.0) == (float("inf"), 1, 0)

    table = "\n".join(report.sample_efficiency_table(tasks))
    assert "| steps to 50% of the oracle's final return | HalfCheetahNoVel-v5 | HopperNoVel-v5 | Walker2dFlicker-v5 |" in table
    assert "| the return, 50% of the oracle's mean | 500.0 | 1000.0 | 250.0 |" in table
    assert "| mvrl | not reached (1 of 5 seeds) | 75,000 (5 of 5 seeds) | 50,000 (5 of 5 seeds) |" in table
    assert "| sac | 75,000 (3 of 3 seeds) | no run | no run |" in table
    assert "| td3 | not reached (0 of 5 seeds) | not reached (0 of 5 seeds) | not reached (0 of 5 seeds) |" in table
    assert "| oracle | 50,000 (5 of 5 seeds) | 50,000 (5 of 5 seeds) | 50,000 (5 of 5 seeds) |" in table


def test_report_aggregates_with_plots_and_waits_for_five_seeds(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import report

    # Fewer bootstrap replications than the page's: the estimates checked here do not depend on them
    monkeypatch.setattr(report, "BOOTSTRAP_REPS", 100)

    results, docs = tmp_path / "results", tmp_path / "docs"
    docs.mkdir()
    aggregate_results(results)
    page = report.benchmarks_page(results, docs)
    partial = page.split("### Across the partially observed tasks, 100,000 steps")[1].split("### No regret")[0]
    assert (
        "| mvrl | 5 | 0.80 [" in partial
        and "| td3 | 5 | 0.13 [0.13, 0.13] | 0.15 [0.15, 0.15] | 0.85 [0.85, 0.85] | 0.87 [" in partial
    )
    assert "| oracle | 5 |" in partial and "| sac |" not in partial.split("Left out")[0]
    assert "Left out, with fewer than 5 seeds on a task: sac (3 of 5 seeds on HalfCheetahNoVel-v5, no run on" in partial
    images = {
        "partial": ("benchmarks_partial_100k_profile.png", "benchmarks_partial_100k_improvement.png"),
        "no regret": ("benchmarks_no_regret_100k_profile.png", "benchmarks_no_regret_100k_improvement.png"),
    }
    assert f"]({images['partial'][0]})" in partial and f"]({images['partial'][1]})" in partial
    no_regret = page.split("#### Across the fully observed originals, 100,000 steps")[1]
    assert f"]({images['no regret'][0]})" in no_regret and f"]({images['no regret'][1]})" in no_regret
    for name in (*images["partial"], *images["no regret"]):
        assert (docs / name).stat().st_size > 1000
    # On the originals MVRL's runs are 0.9 of the oracle's: normalised 0.9 on two tasks, 0.9 x (0.75 ... 1.25) on Hopper-v5
    assert "| mvrl | 5 | 0.90 [" in no_regret and "| oracle | 5 | 1.00 [" in no_regret
    # MVRL's curves there jump from 0 to their final at the last evaluation, which is above half the oracle's mean
    assert "| mvrl | 100,000 (5 of 5 seeds) | 100,000 (5 of 5 seeds) | 100,000 (5 of 5 seeds) |" in no_regret
    # MVSAC and SAC: in HalfCheetah-v5's table, neither in the aggregate nor left out of it; MVSAC's goal waits for the
    # seeds that MVRL has there
    original = page.split("#### HalfCheetah-v5, 100,000 steps")[1].split("####")[0]
    assert "| mvsac | 1, 2, 3 | 950.0 ± 50.0 |" in original and "| sac | 1, 2, 3 | 1000.0 ± 0.0 |" in original
    # Each original's own rliable rows, as a partially observed task's: MVRL's runs all 900 against the oracle's 1000
    assert "| mvrl | 900.0 [900.0, 900.0] |  |\n| oracle | 1000.0 [1000.0, 1000.0] | 0.00 [0.00, 0.00] |\n\n" in original
    assert "Left out of rliable's rows, with fewer than 5 seeds: mvsac (3 seeds), sac (3 seeds)." in original
    # On Hopper-v5 MVRL's 0.9 x (1500 ... 2500) against the oracle's 1500 ... 2500: above in 9 pairs of 25 and level in
    # one (2250), which counts a half; the IQMs are the means of the middle three, 1800 and 2000
    hopper_original = page.split("#### Hopper-v5, 100,000 steps")[1].split("####")[0]
    assert "| mvrl | 1800.0 [" in hopper_original and "| oracle | 2000.0 [" in hopper_original
    assert "| 0.38 [" in hopper_original and "Left out of rliable's rows" not in hopper_original
    aggregate = no_regret.split("### ")[0]
    assert "mvsac" not in aggregate and "sac" not in aggregate
    assert "| HalfCheetah-v5 | within 10% of sac | final / sac's | 0.95 (3 seeds) | waiting for mvsac's seeds 4, 5 |" in page
    # The tasks' own rliable rows, and what they leave out
    hopper = page.split("### HopperNoVel-v5")[1].split("###")[0]
    assert "| mvrl | 1600.0 [" in hopper and "Left out of rliable's rows" not in hopper
    cheetah = page.split("### HalfCheetahNoVel-v5")[1].split("###")[0]
    assert "Left out of rliable's rows, with fewer than 5 seeds: sac (3 seeds)." in cheetah
    # The note is a paragraph of its own, not one more row of the table above it
    assert " |\n\nLeft out of rliable's rows" in cheetah
    # The same results files give the same page, whatever NumPy's global generator was at
    np.random.seed(1)
    assert report.benchmarks_page(results, docs) == page

    # With 3 seeds of MVRL on every task there is no aggregate, and no 3-seed figure in its place, but the steps are there.
    # The oracle normalises each task on MVRL's seeds there, 3 of its 5
    results, docs = tmp_path / "results3", tmp_path / "docs3"
    docs.mkdir()
    aggregate_results(results, mvrl_seeds=3)
    page = report.benchmarks_page(results, docs)
    partial = page.split("### Across the partially observed tasks, 100,000 steps")[1].split("### No regret")[0]
    assert "No aggregate yet: it waits for 5 seeds of mvrl and of the oracle (the normaliser) on every task." in partial
    assert (
        "Left out, with fewer than 5 seeds on a task: mvrl, td3 and oracle (3 of 5 seeds on every task); sac (3 of 5 seeds"
        in partial
    )
    assert "IQM [95% CI]" not in partial and ".png)" not in partial
    assert "| mvrl | not reached (0 of 3 seeds) | 75,000 (3 of 3 seeds) | 50,000 (3 of 3 seeds) |" in partial
    assert not (docs / images["partial"][0]).exists() and not (docs / images["partial"][1]).exists()
    hopper = page.split("### HopperNoVel-v5")[1].split("###")[0]
    assert "rliable's IQM and P(MVRL > algorithm) wait for 5 seeds of mvrl, which has 3 seeds here." in hopper
    # The no-regret pairs have 5 seeds: their aggregate is there
    assert (docs / images["no regret"][0]).exists()


def test_scale_check_summary_names_the_dimensions_it_divides():
    import scale_check

    def record(env: str, seed: int, divisor: list[float], same: bool, updates: int) -> dict:
        return {
            "env": env,
            "seed": seed,
            "divisor": divisor,
            "same_parameters": same,
            "steps": 100 + updates,
            "fitted_on": 101,
        }

    records = [
        record("Small-v0", 100, [1.0, 1.0], True, 100),
        record("Small-v0", 101, [1.0, 1.0], True, 100),
        record("Large-v0", 100, [1.0, 2.5, 1.0], False, 1),
        record("Large-v0", 101, [1.0, 3.0, 1.25], False, 1),
    ]
    rows = scale_check.summary(records).splitlines()[2:]
    assert rows == [
        "| Small-v0 | 100, 101 | none (of 2) | 1 (all) | yes |",
        "| Large-v0 | 100, 101 | [1, 2] (of 3) | 1.00 to 3.00 | (not checked: one update) |",
    ]


def test_tables_hold_back_the_seeds_that_mvrl_has_not_run(tmp_path: Path):
    import report

    results = tmp_path / "results"
    for seed in range(1, 4):
        fake_run(results, "mvrl", "HopperNoVel-v5", seed, [0.0, 100.0])
        fake_run(results, "oracle", "Hopper-v5", seed, [0.0, 1000.0])
        fake_run(results, "mvrl", "Hopper-v5", seed, [0.0, 900.0])
    for seed in range(1, 6):
        fake_run(results, "td3", "HopperNoVel-v5", seed, [0.0, 10.0 * seed])
        fake_run(results, "ablation/mvrl_no_future", "HopperNoVel-v5", seed, [0.0, 50.0 * seed], name="mvrl_no_future")
    # Seeds 4 and 5 of the oracle, and a task without MVRL, whose runs stay as they are
    for seed in (4, 5):
        fake_run(results, "oracle", "Hopper-v5", seed, [0.0, 2000.0])
    fake_run(results, "td3", "PendulumNoVel-v1", 4, [-300.0])
    groups, held = report.hold_back(report.by_task(report.load_runs(results)))
    assert [run.record["seed"] for run in groups[("HopperNoVel-v5", 20_000)]["td3"]] == [1, 2, 3]
    assert [run.record["seed"] for run in groups[("Hopper-v5", 20_000)]["oracle"]] == [1, 2, 3]
    assert [run.record["seed"] for run in groups[("PendulumNoVel-v1", 20_000)]["td3"]] == [4]
    assert sorted((run.name, run.record["env"], run.record["seed"]) for run in held) == [
        ("oracle", "Hopper-v5", 4),
        ("oracle", "Hopper-v5", 5),
        ("td3", "HopperNoVel-v5", 4),
        ("td3", "HopperNoVel-v5", 5),
    ]
    page = report.benchmarks_page(results, tmp_path)
    # TD3's mean is over seeds 1 to 3 (10, 20, 30), and the oracle's too (1000): the share is MVRL's 100 / 1000
    assert "| td3 | 1, 2, 3 | 20.0 ± 10.0 |" in page and "| mvrl | 1, 2, 3 | 100.0 ± 0.0 | 50.0 ± 0.0 | 2.0 | 0.10 |" in page
    assert (
        "Finished but held back until mvrl has their seeds: oracle on Hopper-v5, seeds 4, 5; mvrl_no_future on "
        "HopperNoVel-v5, seeds 4, 5; td3 on HopperNoVel-v5, seeds 4, 5." in page
    )
    # The ablation's variant is held to the suite's mvrl seeds as well: its mean is over 50, 100 and 150
    ablation = page.split("## Ablations")[1]
    assert "| mvrl_no_future | 1, 2, 3 | 100.0 ± 50.0 |" in ablation and "| mvrl | 1, 2, 3 | 100.0 ± 0.0 |" in ablation
    # Nothing held back, nothing said
    assert report.held_back_line([]) == []


def test_a_partial_task_is_normalised_by_the_oracle_on_its_own_mvrl_seeds(tmp_path: Path):
    import report

    # MVRL on seeds 1 to 3 of the partially observed task and of its ablation, but only seed 1 of the original (a
    # no-regret rerun under way): the original's table holds the oracle back to seed 1, the task's must not
    results, docs = tmp_path / "results", tmp_path / "docs"
    docs.mkdir()
    for seed in range(1, 4):
        fake_run(results, "mvrl", "Walker2dFlicker-v5", seed, [0.0, 300.0])
        fake_run(results, "ablation/mvrl_no_future", "Walker2dFlicker-v5", seed, [0.0, 150.0], name="mvrl_no_future")
        fake_run(results, "oracle", "Walker2d-v5", seed, [0.0, 1000.0 * seed])
    fake_run(results, "oracle", "Walker2d-v5", 4, [0.0, 9000.0])
    fake_run(results, "mvrl", "Walker2d-v5", 1, [0.0, 800.0])
    everything = report.by_task(report.load_runs(results))
    groups, held = report.hold_back(everything)
    assert [run.record["seed"] for run in groups[("Walker2d-v5", 20_000)]["oracle"]] == [1]
    oracle = report.normalising_oracle("Walker2dFlicker-v5", 20_000, everything, groups)
    assert [run.record["seed"] for run in oracle] == [1, 2, 3]
    # A task without MVRL is normalised by every oracle seed
    assert len(report.normalising_oracle("Walker2dNoise-v5", 20_000, everything, groups)) == 4
    page = report.benchmarks_page(results, docs)
    task = page.split("### Walker2dFlicker-v5, 20,000 steps")[1].split("###")[0]
    # The oracle's mean over seeds 1 to 3 is 2000: MVRL's share is 300 / 2000, not 300 / 1000
    assert (
        "| oracle | 1, 2, 3 | 2000.0 ± 1000.0 |" in task
        and "| mvrl | 1, 2, 3 | 300.0 ± 0.0 | 150.0 ± 0.0 | 2.0 | 0.15 |" in task
    )
    ablation = page.split("## Ablations")[1]
    assert "| mvrl_no_future | 1, 2, 3 | 150.0 ± 0.0 | 75.0 ± 0.0 | 2.0 | 0.07 |" in ablation
    assert "| oracle | 1, 2, 3 | 2000.0 ± 1000.0 |" in ablation
    # The no-regret table stays on MVRL's seed 1 there: 800 / 1000
    original = page.split("#### Walker2d-v5, 20,000 steps")[1].split("###")[0]
    assert "| mvrl | 1 | 800.0 | 400.0 | 2.0 | 0.80 |" in original and "| oracle | 1 | 1000.0 |" in original
    # The steps to half the oracle's mean are on the same normaliser: 1000, which MVRL's 300 never reaches
    partial = page.split("### Across the partially observed tasks")[1].split("### No regret")[0]
    assert "| the return, 50% of the oracle's mean | no oracle run | no oracle run | 1000.0 |" in partial
    # Seeds 2 and 3 of the oracle are in the task's table, so only seed 4 is held back
    assert "Finished but held back until mvrl has their seeds: oracle on Walker2d-v5, seed 4." in page


def test_mvsac_goals_are_judged_on_the_seeds_they_compare(tmp_path: Path):
    import report

    results = tmp_path / "results"
    for seed in range(1, 6):
        fake_run(results, "mvrl", "PendulumNoVel-v1", seed, [-1000.0, -140.0], steps=30_000)
    for seed, final in enumerate((-120.0, -140.0, -160.0), 1):
        fake_run(results, "mvsac", "PendulumNoVel-v1", seed, [-1000.0, final], steps=30_000)
    for seed in range(1, 4):
        fake_run(results, "mvrl", "HopperNoVel-v5", seed, [0.0, 1300.0], steps=100_000)
        fake_run(results, "td3", "HopperNoVel-v5", seed, [0.0, 1000.0], steps=100_000)
        fake_run(results, "sac", "HopperNoVel-v5", seed, [0.0, 800.0], steps=100_000)
        fake_run(results, "td3_history", "HopperNoVel-v5", seed, [0.0, 1250.0], steps=100_000)
        fake_run(results, "mvsac", "HopperNoVel-v5", seed, [0.0, 1200.0], steps=100_000)
        fake_run(results, "mvrl", "HalfCheetah-v5", seed, [0.0, 2000.0], steps=100_000)
        fake_run(results, "sac", "HalfCheetah-v5", seed, [0.0, 4000.0], steps=100_000)
        fake_run(results, "mvsac", "HalfCheetah-v5", seed, [0.0, 3700.0], steps=100_000)
    groups, _ = report.hold_back(report.by_task(report.load_runs(results)))
    rows = {line.split(" | ")[0][2:]: line for line in report.mvsac_goals(groups) if line.startswith("| ") and " | " in line}
    # Three seeds of the five that MVRL has: no verdict yet, the mean of those three given (-140)
    assert rows["PendulumNoVel-v1"] == (
        "| PendulumNoVel-v1 | mean final of at least -150 | final | -140.0 (3 seeds) | waiting for mvsac's seeds 4, 5 "
        "| -140.0 (met) |"
    )
    # 1.2 x the better of TD3 (1000) and SAC (800) is 1200: met, but td3_history's 1250 is above MVSAC's 1200
    assert rows["HopperNoVel-v5"] == (
        "| HopperNoVel-v5 | at least 1.2 x the better of td3 and sac, and above td3_history | final / the better of td3 "
        "and sac | 1.20 (3 seeds) | no | 1.30 (met) |"
    )
    assert rows["HalfCheetahNoVel-v5"].endswith("| | waiting for mvsac, td3, sac and td3_history | |")
    # 3700 of SAC's 4000 is within 10%; MVRL's 2000 is not
    assert (
        rows["HalfCheetah-v5"]
        == "| HalfCheetah-v5 | within 10% of sac | final / sac's | 0.93 (3 seeds) | yes | 0.50 (not met) |"
    )
    for seed in (4, 5):
        fake_run(results, "mvsac", "PendulumNoVel-v1", seed, [-1000.0, -160.0], steps=30_000)
    groups, _ = report.hold_back(report.by_task(report.load_runs(results)))
    pendulum = next(line for line in report.mvsac_goals(groups) if line.startswith("| PendulumNoVel-v1"))
    # (-120 - 140 - 160 - 160 - 160) / 5 = -148: met
    assert "| -148.0 (5 seeds) | yes |" in pendulum
    # The page carries the goals once an mvsac run exists
    assert "### MVSAC's goals" in report.benchmarks_page(results, tmp_path)


def test_a_goal_measure_is_never_rounded_onto_its_minimum():
    import report

    ratio = report.Goal("HalfCheetah-v5", 100_000, "within 10% of sac", 0.9, better_of=("sac",))
    # 0.895 would print as 0.90, the minimum that it misses: one more decimal says which side of it the measure is
    assert ratio.text_of({"mvrl": 895.0, "sac": 1000.0}, "mvrl") == "0.895"
    assert not ratio.met({"mvrl": 895.0, "sac": 1000.0}, "mvrl")
    assert ratio.text_of({"mvrl": 904.0, "sac": 1000.0}, "mvrl") == "0.904"
    # Away from the minimum, or on it exactly, two decimals as before
    assert ratio.text_of({"mvrl": 870.0, "sac": 1000.0}, "mvrl") == "0.87"
    assert ratio.text_of({"mvrl": 900.0, "sac": 1000.0}, "mvrl") == "0.90"
    final = report.Goal("PendulumNoVel-v1", 30_000, "mean final of at least -150", -150.0)
    assert final.text_of({"mvsac": -150.04}, "mvsac") == "-150.04" and final.text_of({"mvsac": -134.2}, "mvsac") == "-134.2"


def test_the_same_runs_get_the_same_interval_in_every_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import report

    monkeypatch.setattr(report, "BOOTSTRAP_REPS", 200)
    results = tmp_path / "results"
    for seed in range(1, 6):
        # Spread-out finals, so that an interval is no point and a different draw moves it
        fake_run(results, "oracle", "HalfCheetah-v5", seed, [0.0, 1000.0 + 317.0 * seed**2])
        fake_run(results, "mvrl", "HalfCheetah-v5", seed, [0.0, 900.0 + 211.0 * seed])
        fake_run(results, "td3", "HalfCheetah-v5", seed, [0.0, 100.0 * seed**3])
        fake_run(results, "sac", "HalfCheetah-v5", seed, [0.0, 50.0 + 90.0 * (seed % 3)])
    named = report.by_task(report.load_runs(results))[("HalfCheetah-v5", 20_000)]

    def oracle_row(runs_by_name: dict) -> str:
        return next(line for line in report.iqm_rows(runs_by_name) if line.startswith("| oracle |"))

    # The oracle's row, beside one other algorithm or three, and computed after them or before them: a bootstrap that
    # shared one generator across the rows gave the same runs different intervals in different tables
    alone = oracle_row({"mvrl": named["mvrl"], "oracle": named["oracle"]})
    crowded = oracle_row({"mvrl": named["mvrl"], "td3": named["td3"], "sac": named["sac"], "oracle": named["oracle"]})
    assert alone == crowded
    assert alone != "| oracle | " and "[" in alone and alone.split("[")[1].split(",")[0] != alone.split(", ")[1].split("]")[0]
    # Other runs draw other resamples
    assert report.bootstrap_seed(np.ones((5, 1))) != report.bootstrap_seed(np.ones((5, 1)) * 2)
    assert report.bootstrap_seed(np.ones((5, 1))) == report.bootstrap_seed(np.ones((5, 1)))
    # The aggregates too: an algorithm's row does not depend on which others the table holds
    scores = {name: np.array([[run.returns[-1] / 1000.0] for run in runs]) for name, runs in named.items()}
    few, _ = report.aggregate_estimates({name: scores[name] for name in ("mvrl", "oracle")})
    many, _ = report.aggregate_estimates(scores)
    assert few["oracle"] == many["oracle"] and few["mvrl"] == many["mvrl"]


def test_the_measured_throughput_is_on_the_page_beside_the_wall_times(tmp_path: Path):
    import report

    results = tmp_path / "results"
    results.mkdir()
    common = {"env": "HalfCheetah-v5", "threads": 1, "n_envs": 1, "mvrl_kwargs": {}}
    records = [
        {**common, "code": "abc1234", "throughput_ratio_mvrl_over_td3": 0.711, "throughput_ratio_mvsac_over_sac": 0.833},
        {**common, "code": "def5678", "throughput_ratio_mvrl_over_td3": 0.793, "throughput_ratio_mvsac_over_sac": 0.81},
        # Not the default settings, 1 thread and 1 env at a commit: each left out
        {**common, "code": "abc1234", "mvrl_kwargs": {"history_chunk_size": 1}, "throughput_ratio_mvrl_over_td3": 0.5},
        {**common, "code": "abc1234", "threads": 2, "throughput_ratio_mvrl_over_td3": 0.6},
        {**common, "code": "abc1234", "n_envs": 4, "throughput_ratio_mvrl_over_td3": 0.9},
        {**common, "code": "before history_chunk_size", "throughput_ratio_mvrl_over_td3": 0.55},
    ]
    (results / "throughput.jsonl").write_text("".join(json.dumps(record) + "\n" for record in records))
    ratios = report.throughput_ratios(results)
    assert ratios == {("mvrl", "td3"): [0.711, 0.793], ("mvsac", "sac"): [0.833, 0.81]}
    for seed in range(1, 3):
        fake_run(results, "mvsac", "PendulumNoVel-v1", seed, [0.0, -150.0])
        fake_run(results, "sac", "PendulumNoVel-v1", seed, [0.0, -1200.0])
        fake_run(results, "mvrl", "PendulumNoVel-v1", seed, [0.0, -140.0])
    page = report.benchmarks_page(results, tmp_path)
    assert "training throughput of mvrl at 0.71 to 0.79 of td3's (2 runs) and mvsac at 0.81 to 0.83 of sac's (2 runs)." in page
    pendulum = page.split("### PendulumNoVel-v1")[1]
    # Under the table that holds mvsac and sac (and no td3): their measured ratio, not mvrl's
    table_end = pendulum.index("\n\n", pendulum.index("| mvrl |"))
    note = pendulum[table_end:].strip().splitlines()[0]
    assert (
        note.startswith("Training throughput, measured side by side in one process")
        and "mvsac at 0.81 to 0.83 of sac's" in note
    )
    assert "td3" not in note
    # Without measurements, no note
    (results / "throughput.jsonl").unlink()
    assert "measured side by side" not in report.benchmarks_page(results, tmp_path)


def test_nstep_verdict_follows_the_rule_written_first(tmp_path: Path):
    import report

    assert report.nstep_verdict(tmp_path).startswith("Not judged yet: waiting for n_steps=1 seeds 10, 11, 12, 13, 14")
    # n_steps=3 better by 15% of |mean| but on 3 seeds of 5 only: not met
    for seed, (one, three) in zip(
        range(10, 15), [(-200, -120), (-200, -130), (-200, -140), (-200, -210), (-200, -250)], strict=True
    ):
        fake_run(tmp_path, "tuning/pendulum_nstep1", "PendulumNoVel-v1", seed, [one] * 6, 30_000)
        fake_run(tmp_path, "tuning/pendulum_nstep3", "PendulumNoVel-v1", seed, [three] * 6, 30_000)
    verdict = report.nstep_verdict(tmp_path)
    assert "| 3 | -120.0, -130.0, -140.0, -210.0, -250.0 | -170.0 |" in verdict
    assert "+30.0 on the mean (10% of |mean| is 20.0), higher on 3 of 5 seeds" in verdict
    assert "**not met: the default stays 1**" in verdict
    # Better on 4 seeds and by more than 10%: met
    out = tmp_path / "tuning" / "pendulum_nstep3" / "PendulumNoVel-v1_13"
    shutil.rmtree(out)
    fake_run(tmp_path, "tuning/pendulum_nstep3", "PendulumNoVel-v1", 13, [-150] * 6, 30_000)
    assert "**met: n_steps=3 would become the default**" in report.nstep_verdict(tmp_path)


def test_the_state_probe_scores_what_a_linear_map_recovers_and_names_the_removed_dimensions():
    import state_probe

    rng = np.random.default_rng(0)
    inputs = rng.standard_normal((2_000, 4))
    weights = rng.standard_normal((4, 3))
    targets = np.hstack([inputs @ weights, rng.standard_normal((2_000, 1))])
    r2 = state_probe.ridge_r2(inputs[:1_500], targets[:1_500], inputs[1_500:], targets[1_500:], alpha=1e-6)
    # The three linear targets are recovered, the independent noise is not
    assert np.all(r2[:3] > 0.999) and abs(r2[3]) < 0.02
    # HalfCheetahNoVel-v5 removes the velocities of HalfCheetah-v5's observation, 8 to 16
    assert state_probe.removed_dimensions(gym.make("HalfCheetahNoVel-v5")) == tuple(range(8, 17))
    assert state_probe.removed_dimensions(gym.make("HalfCheetahFlicker-v5")) == ()
    # One row per step: the actor's features, the partial observation and the original's, the velocity among them
    model = MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", learning_starts=10, buffer_size=100, seed=1)
    data = state_probe.collect(model.policy, "PendulumNoVel-v1", episodes=2, noise=0.1, seed=5)
    assert len(data) == 2 and all(len(episode["state"]) == 200 for episode in data)
    first = data[0]
    # PendulumNoVel-v1 zeroes the angular velocity, the third dimension, which the original's observation holds: with
    # our wrapper, or the RL Zoo's once rl_zoo3 is imported (which registers its own over ours)
    assert state_probe.removed_dimensions(gym.make("PendulumNoVel-v1")) == (2,)

    class MaskVelocityWrapper(gym.ObservationWrapper):
        """The RL Zoo's wrapper as the probe reads it (importing rl_zoo3 here would patch gymnasium for later tests)."""

        def __init__(self, env: gym.Env):
            super().__init__(env)
            self.mask = np.array([1.0, 1.0, 0.0], dtype=np.float32)

        def observation(self, observation: np.ndarray) -> np.ndarray:
            return observation * self.mask

    assert state_probe.removed_dimensions(MaskVelocityWrapper(gym.make("Pendulum-v1"))) == (2,)
    assert first["observation"].shape == first["state"].shape == (200, 3)
    assert first["features"].shape == (200, model.policy.critic.features_extractor.features_dim)
    assert np.all(first["observation"][:, 2] == 0) and np.any(first["state"][:, 2] != 0)
    np.testing.assert_allclose(first["state"][:, :2], first["observation"][:, :2], rtol=1e-6)
    # The previous observation of a step is the observation of the step before (the first step's is its own)
    np.testing.assert_array_equal(first["previous"][1:], first["observation"][:-1])
    assert set(state_probe.probe(data, alpha=1e-3)) == {"features", "observation", "two_observations"}


def test_a_model_script_refuses_a_normalised_model_and_records_what_it_ran(tmp_path: Path):
    parser = argparse.ArgumentParser()
    results_io.add_model_arguments(parser, ["mvrl", "td3"], tmp_path / "out.jsonl")
    model = tmp_path / "run" / "Pendulum-v1.zip"
    args = parser.parse_args(["--model", str(model), "--env", "Pendulum-v1", "--algo", "td3", "--run", "long/x"])
    TD3("MlpPolicy", "Pendulum-v1", buffer_size=10, seed=4).save(model)
    threads = th.get_num_threads()
    try:
        loaded = results_io.load_model(parser, args, {"td3": TD3})
        assert isinstance(loaded, TD3) and loaded.seed == 4 and th.get_num_threads() == 1
    finally:
        th.set_num_threads(threads)
    # The RL Zoo keeps VecNormalize's statistics in <run>/<env>/vecnormalize.pkl
    (tmp_path / "run" / "Pendulum-v1").mkdir(parents=True)
    (tmp_path / "run" / "Pendulum-v1" / "vecnormalize.pkl").write_bytes(b"")
    with pytest.raises(SystemExit):
        results_io.load_model(parser, args, {"td3": TD3})
    record = results_io.model_record(args, 1000.0, seed=3)
    assert {key: record[key] for key in ("model", "run", "num_timesteps", "env", "algo", "seed", "threads")} == {
        "model": str(model),
        "run": "long/x",
        "num_timesteps": 1000,
        "env": "Pendulum-v1",
        "algo": "td3",
        "seed": 3,
        "threads": 1,
    }
    assert record["commit"] == results_io.commit() and record["machine"] == results_io.machine()


def test_the_policy_check_measures_saturation_and_calibration():
    import policy_check

    # The discounted return from each step to the end
    np.testing.assert_allclose(policy_check.discounted_returns(np.array([1.0, 2.0, 4.0]), 0.5), [3.0, 4.0, 4.0])
    # Two made-up episodes of one-dimensional actions: one truncated (its last step left out of the calibration), one
    # terminated (all its steps count)
    truncated = {
        "pre_tanh": np.array([[5.0], [0.1], [-4.0]]),
        "grad": np.array([[-1.0], [1.0], [-1.0]]),
        "q1": np.array([10.0, 20.0, 99.0]),
        "reward": np.array([1.0, 1.0, 1.0]),
        "x_velocity": np.array([1.0, 2.0, 3.0]),
        "terminated": np.array(False),
    }
    terminated = {**truncated, "pre_tanh": np.array([[0.0], [0.0], [6.0]]), "terminated": np.array(True)}
    for episode in (truncated, terminated):
        episode["action"] = np.tanh(episode["pre_tanh"])
    summary = policy_check.summarise([truncated, terminated], gamma=1.0, horizon=1)
    # Saturated: 5, -4 and 6. Pinned (past 3, the critic pulling inward): 5 and 6, whose gradient -1 points back
    # inside; not -4, for which the same gradient points outward
    assert summary["saturated"] == pytest.approx(3 / 6)
    assert summary["pinned"] == pytest.approx(2 / 6) and summary["saturated_inward"] == pytest.approx(2 / 3)
    # Q1 on the kept steps (2 of the truncated, 3 of the terminated) against the returns that followed
    assert summary["calibration_steps"] == 5
    assert summary["q1"] == pytest.approx(np.mean([10, 20, 10, 20, 99]))
    assert summary["discounted_return"] == pytest.approx(np.mean([3, 2, 3, 2, 1]))
    assert summary["return"] == 3.0 and summary["x_velocity"] == 2.0 and summary["pre_tanh_max"] == 6.0
    # No step's tail inside a truncated episode no longer than the horizon: not measured (None, which JSON has)
    short = policy_check.summarise([truncated], gamma=1.0, horizon=3)
    assert short["q1"] is None and short["discounted_return"] is None and short["calibration_steps"] == 0

    # On a model: the check acts as predict does (the same rewards, step for step), and its gradient is the critic's
    model = MVRL("MlpMultiViewPolicy", "PendulumNoVel-v1", learning_starts=10, buffer_size=100, seed=1)
    episode = policy_check.rollout(model, "PendulumNoVel-v1", seed=3)
    env = gym.make("PendulumNoVel-v1")
    observation, _ = env.reset(seed=3)
    state, start, rewards = model.policy.initial_state(1), True, []
    for _ in range(len(episode["reward"])):
        action, state = model.predict(observation[None], state=state, episode_start=np.array([start]), deterministic=True)
        start = False
        observation, reward, *_ = env.step(action[0])
        rewards.append(reward)
    np.testing.assert_allclose(episode["reward"], rewards, rtol=1e-6)
    assert episode["pre_tanh"].shape == episode["grad"].shape == (200, 1) and episode["q1"].shape == (200,)
    assert np.isnan(episode["x_velocity"]).all() and not bool(episode["terminated"])
    # dQ1/da against a finite difference of the critic at the first step
    observation, _ = gym.make("PendulumNoVel-v1").reset(seed=3)
    pre_tanh, q1, grad = policy_check.actor_and_critic(model, observation, model.policy.initial_state(1))
    inputs = (th.as_tensor(observation[None]), *(th.as_tensor(array) for array in model.policy.initial_state(1)))
    with th.no_grad():
        features = model.policy.critic.features_extractor(*inputs)
        q = [model.policy.critic.q1_forward(features, th.tanh(pre_tanh)[None] + step).item() for step in (-1e-3, 1e-3)]
    assert grad.item() == pytest.approx((q[1] - q[0]) / 2e-3, rel=2e-2, abs=1e-4)
    assert q1 == pytest.approx(sum(q) / 2, abs=1e-3)
    # SB3's TD3 (the oracle): the same measures, on the full observation
    oracle = TD3("MlpPolicy", "Pendulum-v1", learning_starts=10, buffer_size=100, seed=1)
    episode = policy_check.rollout(oracle, "Pendulum-v1", seed=3)
    env = gym.make("Pendulum-v1")
    observation, _ = env.reset(seed=3)
    rewards = []
    for _ in range(len(episode["reward"])):
        observation, reward, *_ = env.step(oracle.predict(observation, deterministic=True)[0])
        rewards.append(reward)
    np.testing.assert_allclose(episode["reward"], rewards, rtol=1e-6)


def test_reproduce_compares_every_episode_and_names_the_first_step_that_differs():
    import reproduce

    timesteps = np.array([200, 400, 600])
    recorded = {"timesteps": timesteps, "results": np.arange(9.0).reshape(3, 3)}
    rerun = {"timesteps": timesteps[:2], "results": recorded["results"][:2].copy()}
    assert reproduce.compare(recorded, rerun)["parts_at"] is None
    rerun["results"][1, 2] += 1e-9
    outcome = reproduce.compare(recorded, rerun)
    assert (outcome["timesteps"], outcome["equal"], outcome["parts_at"]) == ([200, 400], [True, False], 400)
    assert outcome["recorded"] == [1.0, 4.0] and outcome["rerun"][1] == pytest.approx(4.0, abs=1e-8)


def test_reproduce_reruns_a_recorded_run_to_the_bit(tmp_path: Path):
    import reproduce

    job = next(job for job in run.suite_jobs("smoke") if job.algo == "mvrl" and not job.name)
    run.write_result(run.run_job(job, tmp_path / "logs"), tmp_path / "results")
    folder = tmp_path / "results" / job.folder
    # The rerun is the job itself: same command, same schedule, the suite read back from the folder
    assert reproduce.recorded_job(folder, job.steps, tmp_path / "results") == job
    record = reproduce.reproduce(folder, job.steps, results=tmp_path / "results")
    assert (record["timesteps"], record["equal"], record["parts_at"]) == ([200, 400], [True, True], None)
    assert record["run"] == str(job.folder) and record["recorded_commit"] == run.commit(run.ROOT)
    with pytest.raises(ValueError, match="ends before the first evaluation, at 200"):
        reproduce.recorded_job(folder, 100, tmp_path / "results")
    evaluations = dict(np.load(folder / "evaluations.npz"))
    np.savez(folder / "evaluations.npz", **{**evaluations, "timesteps": np.array([200, 300])})
    with pytest.raises(ValueError, match=r"evaluations at \[200, 300\] are not every 200 steps"):
        reproduce.recorded_job(folder, 400, tmp_path / "results")
