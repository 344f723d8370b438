"""
Does this machine compute as the one that recorded a run? Rerun the first steps of a results folder's run with its
command (algorithm, env, seed, hyperparameters, evaluation schedule; ``-n`` cut to ``--steps``) and compare the
evaluations, every episode's return to the bit, with the recorded ones up to that step. Training does not depend on
``-n`` or on the evaluations at fixed hyperparameters, so the two agree where the code and the arithmetic do.

Appends one line to ``benchmarks/results/reproducibility.jsonl``. ``--checkout`` runs another commit's tree (a
``git worktree``), importing its package, with this environment's libraries: one way to tell the code from the
machine when the two part.

    python benchmarks/reproduce.py benchmarks/results/mvrl/HalfCheetahNoVel-v5_4 --steps 15000
    python benchmarks/reproduce.py benchmarks/results/mvrl/HalfCheetahNoVel-v5_1 --steps 15000 --checkout /tmp/1adca98
"""

import argparse
import json
import os
import subprocess
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from results_io import append_result, commit, machine, packages, processor
from run import ROOT, Job, train_command

RESULTS = ROOT / "benchmarks" / "results"
RECORDS = RESULTS / "reproducibility.jsonl"


def recorded_job(folder: Path, steps: int, results: Path = RESULTS) -> Job:
    """
    :param folder: a results folder (``run.json``, ``evaluations.npz``)
    :param steps: where the rerun stops
    :param results: the results root that ``folder`` is under (its suite is the path between the two)
    :return: the folder's job, cut to ``steps``, with the evaluation schedule its evaluations show
    """
    record = json.loads((folder / "run.json").read_text())
    timesteps = np.load(folder / "evaluations.npz")["timesteps"]
    # The RL Zoo evaluates every eval_freq steps from step eval_freq on (one env)
    eval_freq = int(timesteps[0])
    if not np.array_equal(timesteps, eval_freq * np.arange(1, len(timesteps) + 1)):
        raise ValueError(f"{folder}: evaluations at {timesteps.tolist()} are not every {eval_freq} steps")
    if steps < eval_freq:
        raise ValueError(f"--steps {steps} ends before the first evaluation, at {eval_freq}: nothing to compare")
    parts = folder.resolve().relative_to(results.resolve()).parts
    suite = str(Path(*parts[:-2])) if len(parts) > 2 else None
    name = "" if record["name"] == record["algo"] else record["name"]
    return Job(record["algo"], record["env"], record["seed"], steps, name, record["hyperparams"], suite, eval_freq)


def compare(recorded: dict[str, np.ndarray], rerun: dict[str, np.ndarray]) -> dict[str, Any]:
    """
    :param recorded: the recorded ``evaluations.npz``
    :param rerun: the rerun's
    :return: the steps compared, each side's mean returns there, whether every episode's return is equal at each,
        and the first step where they are not (None: equal throughout)
    """
    steps = [int(step) for step in rerun["timesteps"] if step in recorded["timesteps"]]
    where = {int(step): i for i, step in enumerate(recorded["timesteps"])}
    equal = [bool(np.array_equal(recorded["results"][where[step]], rerun["results"][i])) for i, step in enumerate(steps)]
    return {
        "timesteps": steps,
        "recorded": [float(recorded["results"][where[step]].mean()) for step in steps],
        "rerun": [float(rerun["results"][i].mean()) for i in range(len(steps))],
        "equal": equal,
        "parts_at": next((step for step, same in zip(steps, equal, strict=True) if not same), None),
    }


def reproduce(folder: Path, steps: int, checkout: Path = ROOT, results: Path = RESULTS) -> dict[str, Any]:
    """
    Rerun a recorded run's first ``steps`` steps in ``checkout`` (1 torch thread) and compare its evaluations.

    :param folder: the results folder
    :param steps: training steps of the rerun
    :param checkout: the tree whose ``train.py``, hyperparameter files and package run
    :param results: the results root that ``folder`` is under
    :return: the record (also what :func:`compare` returns)
    """
    job = recorded_job(folder, steps, results)
    recorded = json.loads((folder / "run.json").read_text())
    environment = dict(os.environ)
    if checkout.resolve() != ROOT.resolve():
        # Its own package first, whatever this environment has installed
        environment["PYTHONPATH"] = os.pathsep.join(filter(None, [str(checkout), environment.get("PYTHONPATH")]))
    with tempfile.TemporaryDirectory() as logs:
        command = train_command(job, Path(logs), 1, checkout)
        done = subprocess.run(command, cwd=checkout, env=environment, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
        (evaluations,) = Path(logs).glob(f"{job.algo}/{job.env}_*/evaluations.npz")
        rerun = dict(np.load(evaluations))
    return {
        "run": str(folder.resolve().relative_to(results.resolve())),
        "recorded_commit": recorded.get("commit"),
        "recorded_machine": recorded.get("machine"),
        "recorded_date": recorded.get("date"),
        "steps": steps,
        "command": " ".join(["python", *command[1:]]).replace(logs, "LOGS"),
        "checkout": commit(checkout),
        **compare(dict(np.load(folder / "evaluations.npz")), rerun),
        "threads": 1,
        "machine": machine(),
        "processor": processor(),
        "packages": packages(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="a results folder under benchmarks/results/")
    parser.add_argument("--steps", type=int, required=True, help="training steps of the rerun")
    parser.add_argument("--checkout", type=Path, default=ROOT, help="the tree to run (default: this one)")
    parser.add_argument("--record", type=Path, default=RECORDS, help="the jsonl to append to")
    args = parser.parse_args()
    record = reproduce(args.folder, args.steps, args.checkout)
    append_result(args.record, record)
    verdict = "equal to the bit" if record["parts_at"] is None else f"parts at step {record['parts_at']}"
    print(f"{record['run']} at {record['checkout']}, up to {args.steps} steps: {verdict}")
    for step, old, new in zip(record["timesteps"], record["recorded"], record["rerun"], strict=True):
        print(f"  {step}: recorded {old!r}, rerun {new!r}")


if __name__ == "__main__":
    main()
