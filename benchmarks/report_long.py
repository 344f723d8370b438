"""
The ``long`` section of docs/benchmarks.md: the ``long`` suite's runs at 1e6 steps (``benchmarks/run.py long``), per
task beside the oracle, with the RL Zoo's TD3 figure as a reference line, the goals of the suite marked met or not,
and the history GRU's input scale at each checkpoint. Written by ``python benchmarks/report.py long``.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import report
from report import Run, first_step_at, load_runs, mean_std, sort_names, summary
from run import CHECKPOINT_FREQ

# The RL Zoo's benchmark.md figures for TD3 at 1e6 steps: single runs on the v3 tasks. HalfCheetah's reward is the
# same in v5; Hopper's and Walker2d's healthy reward changed, so those two lines are indicative only
ZOO_TD3 = {"HalfCheetah": 9656.0, "Hopper": 3606.0, "Walker2d": 4718.0}
ZOO_SAME_REWARD = ("HalfCheetah",)
# Each task of the suite, the oracle's task, and the algorithms shown on it
TASKS: dict[str, tuple[str, ...]] = {
    "HalfCheetahNoVel-v5": ("mvrl", "td3_history", "mvsac", "oracle"),
    "HopperNoVel-v5": ("mvrl", "oracle"),
    "HalfCheetah-v5": ("mvrl_defaults", "mvrl", "oracle"),
    "Walker2dFlicker-v5": ("mvrl", "oracle"),
}
# The shares of the oracle's mean final return whose first crossing the tables give
SHARES = (0.5, 0.9)
# How many times its value at the first checkpoint a scaled input RMS must reach to count as a stale scale
STALE_FACTOR = 2.0


@dataclass(frozen=True)
class Goal:
    """
    One goal of the long suite: ``name`` on ``env`` reaches ``minimum`` times ``reference``'s mean final return (or
    more than it, with ``strictly``), on the seeds that both have.

    :param text: the goal, as the issue states it
    :param env: the task
    :param name: the algorithm judged
    :param reference: the one it is judged against
    :param minimum: the smallest ratio of mean final returns that meets it
    :param seeds: the seeds it is judged on
    :param strictly: above the reference, not at least ``minimum`` of it
    """

    text: str
    env: str
    name: str
    reference: str
    minimum: float
    seeds: tuple[int, ...]
    strictly: bool = False


GOALS = (
    Goal("MVRL ≥ 0.9× the oracle on HalfCheetahNoVel-v5", "HalfCheetahNoVel-v5", "mvrl", "oracle", 0.9, (1, 2)),
    Goal("MVRL ≥ 0.9× the oracle on HopperNoVel-v5", "HopperNoVel-v5", "mvrl", "oracle", 0.9, (1, 2)),
    Goal(
        "MVRL at the class defaults within 10% of TD3 on HalfCheetah-v5",
        "HalfCheetah-v5",
        "mvrl_defaults",
        "oracle",
        0.9,
        (1,),
    ),
    Goal("MVRL above td3_history on HalfCheetahNoVel-v5", "HalfCheetahNoVel-v5", "mvrl", "td3_history", 1.0, (1,), True),
    Goal("MVSAC within 10% of MVRL on HalfCheetahNoVel-v5", "HalfCheetahNoVel-v5", "mvsac", "mvrl", 0.9, (1,)),
)


def oracle_runs(runs: list[Run], env: str) -> list[Run]:
    """
    :param runs: every run of the suite
    :param env: a task
    :return: the oracle's runs on its fully observed original (the task itself for an original)
    """
    original = report.base_env_id(env)
    return [run for run in runs if run.name == "oracle" and run.record["env"] == original]


def task_runs(runs: list[Run], env: str) -> dict[str, list[Run]]:
    """
    :param runs: every run of the suite
    :param env: a task
    :return: its runs by algorithm, the oracle's from the fully observed original
    """
    by_name: dict[str, list[Run]] = {}
    for name in TASKS[env]:
        chosen = oracle_runs(runs, env) if name == "oracle" else [r for r in runs if r.name == name and r.record["env"] == env]
        if chosen:
            by_name[name] = sorted(chosen, key=lambda run: run.record["seed"])
    return by_name


def zoo_reference(env: str) -> tuple[str, float] | None:
    """
    :param env: a task
    :return: the RL Zoo's TD3 line for it, labelled with its caveats, or None
    """
    body = report.base_env_id(env).split("-")[0]
    if body not in ZOO_TD3:
        return None
    caveat = "v3, one run" if body in ZOO_SAME_REWARD else "v3, one run, another reward: indicative"
    return f"RL Zoo TD3 at 1e6 ({caveat})", ZOO_TD3[body]


def task_table(by_name: dict[str, list[Run]]) -> list[str]:
    """
    :param by_name: one task's runs by algorithm
    :return: Markdown rows: seeds, final and last-5 returns, share of the oracle, steps to each share, wall time
    """
    oracle = summary(by_name["oracle"])["final"] if "oracle" in by_name else None
    shares = " | ".join(f"steps to {share:.0%} of the oracle" for share in SHARES)
    lines = [f"| algorithm | seeds | final | last 5 | share of the oracle | {shares} | wall time (h) |"]
    lines.append("|" + "---|" * (6 + len(SHARES)))
    for name in sort_names(list(by_name)):
        runs = by_name[name]
        stats = summary(runs)
        share = "" if oracle is None or name == "oracle" else f"{stats['final'] / oracle:.2f}"
        steps = []
        for fraction in SHARES:
            if oracle is None:
                steps.append("")
                continue
            reached = [first_step_at(run, fraction * oracle) for run in runs]
            median = float(np.median(reached))
            steps.append(
                f"{median / 1e3:.0f}k ({sum(np.isfinite(reached))} of {len(runs)})"
                if np.isfinite(median)
                else f"not reached ({sum(np.isfinite(reached))} of {len(runs)})"
            )
        hours = ", ".join(f"{run.record['seconds'] / 3600:.1f}" for run in runs)
        seeds = ", ".join(str(run.record["seed"]) for run in runs)
        lines.append(
            f"| {name} | {seeds} | {mean_std(stats['final'], stats['final_std'])} | "
            f"{mean_std(stats['last5'], stats['last5_std'])} | {share} | {' | '.join(steps)} | {hours} |"
        )
    return lines


def goal_line(goal: Goal, runs: list[Run]) -> str:
    """
    :param goal: a goal
    :param runs: every run of the suite
    :return: a Markdown bullet: met, not met, or waiting for the seeds it is judged on
    """
    by_name = task_runs(runs, goal.env)
    seeds = {name: {run.record["seed"] for run in by_name.get(name, [])} for name in (goal.name, goal.reference)}
    missing = {name: sorted(set(goal.seeds) - have) for name, have in seeds.items() if set(goal.seeds) - have}
    if missing:
        waiting = "; ".join(
            f"{name} seed{'s' if len(left) > 1 else ''} {', '.join(map(str, left))}" for name, left in missing.items()
        )
        return f"- {goal.text}: **not judged yet** (waiting for {waiting})."

    def mean_final(name: str) -> float:
        return float(np.mean([run.returns[-1] for run in by_name[name] if run.record["seed"] in goal.seeds]))

    ratio = mean_final(goal.name) / mean_final(goal.reference)
    met = ratio > goal.minimum if goal.strictly else ratio >= goal.minimum
    seeds_text = f"seed{'s' if len(goal.seeds) > 1 else ''} {', '.join(map(str, goal.seeds))}"
    return (
        f"- {goal.text}: **{'met' if met else 'not met'}**, {ratio:.3f}× on the mean final return of {seeds_text} "
        f"({mean_final(goal.name):.1f} against {mean_final(goal.reference):.1f})."
    )


# The rule for mvrl.yml's and mvsac.yml's one per-task setting, the HalfCheetah-v5 input scale (docs/design.md, "The
# per-task setting at 1e6 steps", written before its runs): the class defaults' run at this share of TD3's, both on
# the final return and on the mean of the last 5 evaluations
SETTING_RULE_ENV = "HalfCheetah-v5"
SETTING_RULE_SHARE = 0.9


def setting_rule_line(runs: list[Run]) -> str:
    """
    :param runs: every run of the suite
    :return: a Markdown bullet: the rule's outcome on seed 1, or what it waits for
    """
    by_name = task_runs(runs, SETTING_RULE_ENV)
    text = f"- The {SETTING_RULE_ENV} per-task setting (rule written 2026-12-24, before its runs, docs/design.md)"
    chosen = {name: [run for run in by_name.get(name, []) if run.record["seed"] == 1] for name in ("mvrl_defaults", "oracle")}
    waiting = [f"{name} seed 1" for name, found in chosen.items() if not found]
    if waiting:
        return f"{text}: **not judged yet** (waiting for {'; '.join(waiting)})."
    (defaults,), (oracle,) = chosen["mvrl_defaults"], chosen["oracle"]
    final = defaults.returns[-1] / oracle.returns[-1]
    last5 = float(np.mean(defaults.returns[-5:]) / np.mean(oracle.returns[-5:]))
    passed = final >= SETTING_RULE_SHARE and last5 >= SETTING_RULE_SHARE
    outcome = (
        "**passes on seed 1**: to be confirmed on tuning seed 100 before the entries change"
        if passed
        else "**fails**: the entries keep the running scale"
    )
    return (
        f"{text}: {outcome}; the class defaults at {final:.3f}× TD3 on the final return and {last5:.3f}× on the mean "
        f"of the last 5 evaluations (both must reach {SETTING_RULE_SHARE:g})."
    )


def final_model_records(runs: list[Run], path: Path) -> list[dict]:
    """
    :param runs: every run of the suite
    :param path: a jsonl of records about models (``state_probe.jsonl``, ``policy_check.jsonl``)
    :return: the records of the runs' final models, in the file's order (a record of an earlier checkpoint, or of a
        run that is not in the results, is left out)
    """
    records = [json.loads(line) for line in path.read_text().splitlines() if line] if path.is_file() else []
    finished = {f"long/{run.name}/{run.record['env']}_{run.record['seed']}": run for run in runs}
    kept = []
    for record in records:
        run = finished.get(record.get("run") or "")
        if run is not None and record["num_timesteps"] == run.record["steps"]:
            kept.append(record)
    return kept


def probe_lines(runs: list[Run], probes: Path) -> list[str]:
    """
    :param runs: every run of the suite
    :param probes: ``state_probe.jsonl``
    :return: Markdown rows of the state-probe records of the runs' final models (none: no row)
    """
    rows = []
    for record in final_model_records(runs, probes):
        r2 = record["r2"]
        rows.append(
            f"| {record['run'].removeprefix('long/')} | {r2['features']['removed']:.3f} | "
            f"{r2['two_observations']['removed']:.3f} | {r2['observation']['removed']:.3f} | {record['steps']} |"
        )
    if not rows:
        return []
    return [
        "",
        "### Does the representation hold the state?",
        "",
        "`benchmarks/state_probe.py` on each finished run's final model: the held-out R^2 of a linear probe to the "
        "dimensions the task removes, from the actor's features, from the last two observations and from the "
        "observation alone, on the states of the model's own policy (its deterministic action plus noise 0.1; the "
        "last of 4 episodes held out).",
        "",
        "| run | features | two observations | observation | probe steps |",
        "|---|---|---|---|---|",
        *rows,
    ]


def _number(value: float | None) -> str:
    """:return: ``value`` with one decimal, or a dash for None (not measured)"""
    return "-" if value is None else f"{value:.1f}"


def policy_check_lines(runs: list[Run], checks: Path) -> list[str]:
    """
    :param runs: every run of the suite
    :param checks: ``policy_check.jsonl``
    :return: Markdown rows of the policy checks of the runs' final models (none: no row)
    """
    records = final_model_records(runs, checks)
    rows = []
    for record in records:
        velocity = "" if record["x_velocity"] is None else f"{record['x_velocity']:.2f}"
        rows.append(
            f"| {record['run'].removeprefix('long/')} | {record['return']:.1f} | {velocity} | {record['saturated']:.3f} | "
            f"{record['pre_tanh_mean']:.2f} / {record['pre_tanh_max']:.1f} | {record['pinned']:.3f} | "
            f"{_number(record['q1'])} / {_number(record['discounted_return'])} | {record['episodes']} |"
        )
    if not rows:
        return []
    return [
        "",
        "### Does the policy use what it knows?",
        "",
        "`benchmarks/policy_check.py` on each finished run's final model, on its own deterministic episodes: the share "
        "of action components at the bounds (|a| > 0.99); the actor's output before its tanh (mean and largest size); "
        f"pinned, the share of components past {records[0]['pinned_pre_tanh']:g} before the tanh (which passes the actor "
        "under 1% of the critic's gradient) while the critic's gradient points back inside; and the critic's Q1 beside "
        f"the discounted return that followed (a truncated episode's last {records[0]['horizon']} steps left out).",
        "",
        "| run | return | x-velocity | saturated | pre-tanh mean / max | pinned | Q1 / discounted return | episodes |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]


def scale_records(folder: Path) -> list[dict]:
    """
    :param folder: a run's results folder
    :return: its ``history_input_scale.jsonl`` records at the regular checkpoints, every ``CHECKPOINT_FREQ`` steps
        (none for a model without a history GRU). Those of the checkpoints written at a stop are left out, so that
        the first, the middle and the stale record do not depend on when the sittings stopped.
    """
    path = folder / "history_input_scale.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines() if line] if path.is_file() else []
    return [record for record in records if record["step"] % CHECKPOINT_FREQ == 0]


def scale_line(label: str, records: list[dict]) -> str:
    """
    :param label: the run
    :param records: its input-scale records, one per checkpoint
    :return: a Markdown row: the largest scaled RMS (and its dimension) at the first, middle and last checkpoints, and
        the first checkpoint at which some dimension's scaled RMS reached :data:`STALE_FACTOR` times its first value
    """
    scaled = np.array([record["scaled_rms"] for record in records])
    steps = [record["step"] for record in records]
    picks = sorted({0, len(records) // 2, len(records) - 1})
    cells = [f"{scaled[i].max():.2f} (dim {int(scaled[i].argmax())}) at {steps[i] / 1e3:.0f}k" for i in picks]
    grown = np.flatnonzero((scaled >= STALE_FACTOR * scaled[0]).any(axis=1))
    stale = f"{steps[grown[0]] / 1e3:.0f}k" if len(grown) else "never"
    return f"| {label} | {' / '.join(cells)} | {stale} |"


def long_section(results: Path, docs: Path) -> str:
    """
    :param results: the ``long`` suite's results folder (``benchmarks/results/long``)
    :param docs: where the learning-curve PNGs go
    :return: the section's Markdown
    """
    runs = load_runs(results) if results.is_dir() else []
    lines = [
        "<!-- Written by benchmarks/report.py long from benchmarks/results/long/ alone: edit the script, not this. -->",
        "",
        "The `long` suite (`python benchmarks/run.py long`): the protocol of the `mujoco` suite at the budget users run, "
        "1e6 steps, with the RL Zoo's deterministic evaluation of 10 episodes every 2e4 steps, one torch thread per run "
        "and MVRL at the class defaults. Jobs resume from checkpoints across sittings (`resumed_at` in each `run.json`).",
        "",
        f"Runs finished: {len(runs)} of 14.",
        "",
        "Goals at 1e6 steps, each judged on the mean final return of the seeds named:",
        "",
        *(goal_line(goal, runs) for goal in GOALS),
        setting_rule_line(runs),
    ]
    for env in TASKS:
        by_name = task_runs(runs, env)
        if not by_name:
            lines += ["", f"### {env}", "", "No run finished yet."]
            continue
        image = docs / f"benchmarks_long_{env}.png"
        report.plot_task(f"{env}, 1e6 steps", by_name, image, reference=zoo_reference(env))
        lines += ["", f"### {env}", "", f"![{env} at 1e6 steps]({image.name})", "", *task_table(by_name)]
        reference = zoo_reference(env)
        if reference is not None:
            lines += ["", f"The dashed line: {reference[0]}, {reference[1]:.0f}; a reference line, not a baseline."]
    lines += probe_lines(runs, results.parent / "state_probe.jsonl")
    lines += policy_check_lines(runs, results.parent / "policy_check.jsonl")
    scaled = [(folder, records) for folder in sorted(results.glob("*/*")) if (records := scale_records(folder))]
    if scaled:
        lines += [
            "",
            "### The history GRU's input scale",
            "",
            f"At each regular checkpoint (every {CHECKPOINT_FREQ / 1e3:.0f}k steps; those written at a stop are left out) "
            "the RMS per observed dimension of the GRU's scaled input over the newest 1e4 transitions. A scale fitted on "
            "the exploration steps goes stale when the agent later reaches faster states: the largest scaled RMS then "
            f"grows. Stale: some dimension at {STALE_FACTOR:g}× its value at the first regular checkpoint.",
            "",
            "| run | largest scaled RMS: first / middle / last checkpoint | stale from |",
            "|---|---|---|",
            *(scale_line(f"{folder.parent.name} {folder.name}", records) for folder, records in scaled),
        ]
    return "\n".join(lines) + "\n"
