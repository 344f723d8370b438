"""The long suite's section of docs/benchmarks.md: tables, goals and input-scale records from made-up runs."""

import json
import sys
from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import report_long  # noqa: E402
import run  # noqa: E402


def fake_long_run(results: Path, name: str, env: str, seed: int, returns: list[float], seconds: float = 7200.0) -> Path:
    """A results folder of the long suite, as run.py writes it, evaluations every 2e4 steps."""
    out = results / name / f"{env}_{seed}"
    out.mkdir(parents=True)
    timesteps = np.arange(1, len(returns) + 1) * 20_000
    np.savez(out / "evaluations.npz", timesteps=timesteps, results=np.repeat(np.array(returns)[:, None], 10, axis=1))
    algo = "td3" if name == "oracle" else ("mvrl" if name.startswith("mvrl") else name)
    record = {"algo": algo, "name": name, "env": env, "seed": seed, "steps": int(timesteps[-1]), "hyperparams": {}}
    record.update(seconds=seconds, threads=1, resumed_at=[500_000], commit="abc1234", machine="x86_64 test")
    (out / "run.json").write_text(json.dumps(record))
    return out


def test_the_suite_lists_its_jobs_in_the_issue_order():
    jobs = run.suite_jobs("long")
    names = [(job.name or job.algo, job.env, job.seed) for job in jobs]
    assert names[:4] == [
        ("mvrl", "HalfCheetahNoVel-v5", 1),
        ("oracle", "HalfCheetah-v5", 1),
        ("mvrl", "HopperNoVel-v5", 1),
        ("oracle", "Hopper-v5", 1),
    ]
    assert len(jobs) == 14 and [job.seed for job in jobs].index(2) == 10
    assert all(job.steps == 1_000_000 and job.eval_freq == 20_000 and job.suite == "long" for job in jobs)
    # The class defaults on HalfCheetah-v5, whatever mvrl.yml's entry for it sets
    defaults = next(job for job in jobs if job.name == "mvrl_defaults")
    assert defaults.env == "HalfCheetah-v5" and defaults.hyperparams["policy_kwargs"]["history_scale_fixed"] is True
    assert next(job for job in jobs if job.name == "" and job.env == "HalfCheetah-v5").hyperparams == {}


def test_goals_wait_for_their_seeds_then_are_judged(tmp_path: Path):
    results, docs = tmp_path / "long", tmp_path / "docs"
    docs.mkdir()
    curve = list(np.linspace(100, 1000, 50))
    fake_long_run(results, "mvrl", "HalfCheetahNoVel-v5", 1, [0.95 * value for value in curve])
    fake_long_run(results, "oracle", "HalfCheetah-v5", 1, curve)
    fake_long_run(results, "td3_history", "HalfCheetahNoVel-v5", 1, [0.5 * value for value in curve])
    fake_long_run(results, "mvsac", "HalfCheetahNoVel-v5", 1, [0.8 * value for value in curve])
    section = report_long.long_section(results, docs)
    assert "Runs finished: 4 of 14." in section
    # Two seeds are needed for the first goal: seed 1 alone does not judge it
    assert (
        "- MVRL ≥ 0.9× the oracle on HalfCheetahNoVel-v5: **not judged yet** (waiting for mvrl seed 2; oracle seed 2)"
        in section
    )
    assert (
        "- MVRL above td3_history on HalfCheetahNoVel-v5: **met**, 1.900× on the mean final return of seed 1 (950.0" in section
    )
    # 0.8 / 0.95 = 0.842 of MVRL: below the 0.9 the goal asks for
    assert "- MVSAC within 10% of MVRL on HalfCheetahNoVel-v5: **not met**, 0.842×" in section
    # The task's table: the share of the oracle, the steps to 50% and 90% of its final return (500 and 900)
    row = next(line for line in section.splitlines() if line.startswith("| mvrl | 1 |"))
    first_50, first_90 = (20_000 * (np.flatnonzero(0.95 * np.array(curve) >= share)[0] + 1) for share in (500, 900))
    assert (first_50, first_90) == (500_000, 960_000)
    assert "| 0.95 | 500k (1 of 1) | 960k (1 of 1) | 2.0 |" in row
    assert "not reached (0 of 1)" in next(line for line in section.splitlines() if line.startswith("| td3_history |"))
    assert (docs / "benchmarks_long_HalfCheetahNoVel-v5.png").is_file()
    assert "RL Zoo TD3 at 1e6 (v3, one run), 9656" in section
    assert "### HopperNoVel-v5\n\nNo run finished yet." in section
    # The second seeds: the goal is judged on the mean of both
    fake_long_run(results, "mvrl", "HalfCheetahNoVel-v5", 2, [0.8 * value for value in curve])
    fake_long_run(results, "oracle", "HalfCheetah-v5", 2, curve)
    section = report_long.long_section(results, docs)
    assert "- MVRL ≥ 0.9× the oracle on HalfCheetahNoVel-v5: **met**, 0.875×" not in section
    assert (
        "- MVRL ≥ 0.9× the oracle on HalfCheetahNoVel-v5: **not met**, 0.875× on the mean final return of seeds 1, 2"
        in section
    )


def test_the_input_scale_table_says_when_the_scale_went_stale(tmp_path: Path):
    results = tmp_path / "long"
    out = fake_long_run(results, "mvrl", "HalfCheetahNoVel-v5", 1, [1.0] * 50)
    records = [
        {"step": 50_000 * (i + 1), "scaled_rms": [1.0, 1.5 + 0.1 * i], "raw_rms": [1.0, 3.0], "divisor": [1, 2]}
        for i in range(20)
    ]
    # Checkpoints written at a stop, between the regular ones: an early one with a small RMS, which as the first
    # record would make the scale stale from the next one on, and two that would move the middle record
    stops = [
        {"step": step, "scaled_rms": [1.0, rms], "raw_rms": [1.0, 3.0], "divisor": [1, 2]}
        for step, rms in ((18_577, 0.5), (263_550, 9.0), (330_364, 9.0))
    ]
    lines = sorted(records + stops, key=lambda record: record["step"])
    (out / "history_input_scale.jsonl").write_text("".join(json.dumps(record) + "\n" for record in lines))
    section = report_long.long_section(results, tmp_path)
    row = next(line for line in section.splitlines() if line.startswith("| mvrl HalfCheetahNoVel-v5_1 |"))
    # 1.5 doubles to 3.0 at the 16th regular record (1.5 + 1.5), step 800k; the stops' records count for nothing
    assert row == "| mvrl HalfCheetahNoVel-v5_1 | 1.50 (dim 1) at 50k / 2.50 (dim 1) at 550k / 3.40 (dim 1) at 1000k | 800k |"


def test_the_per_task_setting_rule_needs_both_shares_of_td3(tmp_path: Path):
    results, docs = tmp_path / "long", tmp_path / "docs"
    docs.mkdir()
    oracle = [1000.0] * 50
    fake_long_run(results, "oracle", "HalfCheetah-v5", 1, oracle)
    assert "(waiting for mvrl_defaults seed 1)" in report_long.long_section(results, docs)
    # Within 10% at the end, but only after a last-5 mean below 0.9 of TD3's: one evaluation does not decide
    fake_long_run(results, "mvrl_defaults", "HalfCheetah-v5", 1, [800.0] * 46 + [800.0, 800.0, 800.0, 950.0])
    section = report_long.long_section(results, docs)
    assert "**fails**: the entries keep the running scale; the class defaults at 0.950× TD3 on the final return" in section
    assert "0.830× on the mean of the last 5 evaluations" in section
    # Both at 0.9 or above: it passes, to be confirmed on a tuning seed
    fake_long_run(tmp_path / "both", "oracle", "HalfCheetah-v5", 1, oracle)
    fake_long_run(tmp_path / "both", "mvrl_defaults", "HalfCheetah-v5", 1, [900.0] * 50)
    section = report_long.long_section(tmp_path / "both", docs)
    line = next(line for line in section.splitlines() if "per-task setting" in line)
    assert "**passes on seed 1**: to be confirmed on tuning seed 100" in line and "0.900× TD3 on the final return" in line, (
        line
    )


def test_the_state_probe_of_a_final_model_is_shown_with_its_run(tmp_path: Path):
    results, docs = tmp_path / "long", tmp_path / "docs"
    docs.mkdir()
    fake_long_run(results, "mvrl", "HalfCheetahNoVel-v5", 1, [500.0] * 50)
    r2 = {"features": {"removed": 0.95}, "two_observations": {"removed": 0.91}, "observation": {"removed": 0.66}}
    records = [
        # The final model's record, one of a checkpoint before the end, one of a run not in the suite's results
        {"run": "long/mvrl/HalfCheetahNoVel-v5_1", "num_timesteps": 1_000_000, "steps": 4000, "r2": r2},
        {"run": "long/mvrl/HalfCheetahNoVel-v5_1", "num_timesteps": 400_000, "steps": 4000, "r2": r2},
        {"run": "long/mvrl/HopperNoVel-v5_1", "num_timesteps": 1_000_000, "steps": 4000, "r2": r2},
        {"run": None, "num_timesteps": 1_000_000, "steps": 4000, "r2": r2},
    ]
    (tmp_path / "state_probe.jsonl").write_text("".join(json.dumps(record) + "\n" for record in records))
    section = report_long.long_section(results, docs)
    rows = [line for line in section.splitlines() if line.startswith("| mvrl/")]
    assert rows == ["| mvrl/HalfCheetahNoVel-v5_1 | 0.950 | 0.910 | 0.660 | 4000 |"]


def test_the_policy_check_of_a_final_model_is_shown_with_its_run(tmp_path: Path):
    results, docs = tmp_path / "long", tmp_path / "docs"
    docs.mkdir()
    fake_long_run(results, "mvrl", "HalfCheetahNoVel-v5", 1, [500.0] * 50)
    fake_long_run(results, "mvrl", "PendulumNoVel-v1", 1, [-150.0] * 50)
    check = {"return": 4030.4, "x_velocity": 4.4748, "saturated": 0.5478, "pre_tanh_mean": 4.529, "pre_tanh_max": 32.73}
    check.update(pinned=0.0707, q1=353.12, discounted_return=409.78, episodes=3, horizon=400, pinned_pre_tanh=3.0)
    records = [
        # The final model's, one of an earlier checkpoint, one of a run not in the results; a task without x-velocity
        {"run": "long/mvrl/HalfCheetahNoVel-v5_1", "num_timesteps": 1_000_000, **check},
        {"run": "long/mvrl/HalfCheetahNoVel-v5_1", "num_timesteps": 500_000, **check, "return": 1.0},
        {"run": "long/mvrl/HopperNoVel-v5_1", "num_timesteps": 1_000_000, **check},
        {"run": "long/mvrl/PendulumNoVel-v1_1", "num_timesteps": 1_000_000, **check, "x_velocity": None},
    ]
    (tmp_path / "policy_check.jsonl").write_text("".join(json.dumps(record) + "\n" for record in records))
    section = report_long.long_section(results, docs)
    assert "### Does the policy use what it knows?" in section and "last 400 steps left out" in section
    rows = [line for line in section.splitlines() if line.startswith("| mvrl/")]
    assert rows == [
        "| mvrl/HalfCheetahNoVel-v5_1 | 4030.4 | 4.47 | 0.548 | 4.53 / 32.7 | 0.071 | 353.1 / 409.8 | 3 |",
        "| mvrl/PendulumNoVel-v1_1 | 4030.4 |  | 0.548 | 4.53 / 32.7 | 0.071 | 353.1 / 409.8 | 3 |",
    ]
    # Without records, no section
    (tmp_path / "policy_check.jsonl").unlink()
    assert "Does the policy use" not in report_long.long_section(results, docs)
