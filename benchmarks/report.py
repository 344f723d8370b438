"""
Rebuild the benchmark report from the results files of ``benchmarks/run.py`` alone.

- ``python benchmarks/report.py benchmarks``: the suites' results in ``docs/benchmarks.md``, between its
  ``report:begin`` and ``report:end`` markers, and a learning-curve PNG per task and per ablated task beside it, from
  the ``quick``, ``mujoco`` and ``ablation`` results (``results/<algo>/<env>_<seed>/`` and ``results/ablation/...``).
- ``python benchmarks/report.py tuning``: the tuning table (``results/tuning/...``), written into
  ``docs/design.md`` between its ``tuning:begin`` and ``tuning:end`` markers.
- ``python benchmarks/report.py long``: the ``long`` suite at 1e6 steps (``results/long/...``), written into
  ``docs/benchmarks.md`` between its ``long:begin`` and ``long:end`` markers (``benchmarks/report_long.py``).
"""

import argparse
import hashlib
import json
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_mvrl.envs.registration import base_env_id

RESULTS = Path(__file__).resolve().parent / "results"
DOCS = Path(__file__).resolve().parents[1] / "docs"
BASELINES = ("td3", "sac", "td3_history", "ppo_lstm")
# The order of the algorithms in tables and plots
ORDER = ("mvrl", "mvrl_clustering", "mvsac", *BASELINES, "oracle")
# The suites' own MVRL runs that the ablation tables show beside its variants
ABLATION_REFERENCES = ("mvrl", "mvrl_clustering")
# The mujoco suite's partially observed tasks, aggregated across, and with their fully observed originals, the no-regret
# pairs
PARTIAL_TASKS = ("HalfCheetahNoVel-v5", "HopperNoVel-v5", "Walker2dFlicker-v5")
# The no-regret pair on each fully observed original, the one pair aggregated across them
NO_REGRET_PAIR = ("mvrl", "oracle")
# rliable's IQM and probability of improvement are computed from this many seeds or more, never fewer
MIN_SEEDS = 5
# Bootstrap replications of every interval on the page
BOOTSTRAP_REPS = 2000
# The share of the oracle's final return whose first crossing measures sample efficiency
SHARE = 0.5
# The pairs whose training throughput benchmarks/throughput.py measures side by side in one process: (ours, SB3's)
SPEED_PAIRS = (("mvrl", "td3"), ("mvsac", "sac"))


@dataclass
class Run:
    """
    One finished job, as its results folder holds it.

    :param record: its ``run.json``
    :param timesteps: evaluation steps
    :param returns: mean evaluation return at each of them
    """

    record: dict
    timesteps: np.ndarray
    returns: np.ndarray

    @property
    def name(self) -> str:
        """The algorithm's (or variant's) name."""
        return self.record["name"]


def load_runs(folder: Path) -> list[Run]:
    """
    Every finished job under ``folder`` (one level of algorithm or variant folders).

    :param folder: ``results`` or one of its suite folders
    :return: the runs, sorted by folder
    """
    runs = []
    for run_file in sorted(folder.glob("*/*/run.json")):
        evaluations = np.load(run_file.parent / "evaluations.npz")
        runs.append(Run(json.loads(run_file.read_text()), evaluations["timesteps"], evaluations["results"].mean(axis=1)))
    return runs


def by_task(runs: list[Run]) -> dict[tuple[str, int], dict[str, list[Run]]]:
    """
    :param runs: runs
    :return: runs grouped by (env, steps), then by name, seeds sorted
    """
    groups: dict[tuple[str, int], dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
    for run in sorted(runs, key=lambda run: run.record["seed"]):
        groups[(run.record["env"], run.record["steps"])][run.name].append(run)
    return groups


def hold_back(
    groups: dict[tuple[str, int], dict[str, list[Run]]],
    reference: str = "mvrl",
    seeds_from: dict[tuple[str, int], dict[str, list[Run]]] | None = None,
) -> tuple[dict[tuple[str, int], dict[str, list[Run]]], list[Run]]:
    """
    Each task's runs on the seeds that ``reference`` has there, so that no mean is over more seeds than the one it is
    compared with: the seeds of a suite are run in turn, the baselines' first, and a table fills up seed by seed.

    :param groups: runs by task, then by name (:func:`by_task`)
    :param reference: the algorithm that every table compares with
    :param seeds_from: the runs whose ``reference`` seeds decide, by task, then by name (default: ``groups``); an
        ablation's variants are held to the seeds of the suite's own MVRL run that its table shows beside them
    :return: the groups with only those seeds (tasks without a ``reference`` run as they are), and the runs held back
    """
    seeds_from = groups if seeds_from is None else seeds_from
    kept: dict[tuple[str, int], dict[str, list[Run]]] = {}
    held: list[Run] = []
    for task, named in groups.items():
        seeds = {run.record["seed"] for run in seeds_from.get(task, {}).get(reference, [])}
        kept[task] = {}
        for name, runs in named.items():
            # A task without a reference run is shown as it is
            shown = [run for run in runs if not seeds or run.record["seed"] in seeds]
            held += [run for run in runs if seeds and run.record["seed"] not in seeds]
            if shown:
                kept[task][name] = shown
    return kept, held


def normalising_oracle(
    env: str,
    steps: int,
    everything: dict[tuple[str, int], dict[str, list[Run]]],
    groups: dict[tuple[str, int], dict[str, list[Run]]],
    reference: str = "mvrl",
) -> list[Run]:
    """
    The oracle's runs that a partially observed task (or its ablation) is normalised by: those on its fully observed
    original, on the seeds that ``reference`` has on the task itself in the suite. Not the original's own table:
    :func:`hold_back` cuts that one to the seeds ``reference`` has on the original, which a rerun of the no-regret row
    alone can leave at fewer.

    :param env: the partially observed task
    :param steps: its budget
    :param everything: every run, by task, then by name (:func:`by_task`)
    :param groups: the same as the tables show them (:func:`hold_back`)
    :param reference: the algorithm that every table compares with
    :return: the oracle's runs, seeds sorted (all of them if ``reference`` has no run on the task)
    """
    seeds = {run.record["seed"] for run in groups.get((env, steps), {}).get(reference, [])}
    oracle = everything.get((base_env_id(env), steps), {}).get("oracle", [])
    return [run for run in oracle if not seeds or run.record["seed"] in seeds]


def held_back_line(held: list[Run], reference: str = "mvrl") -> list[str]:
    """The runs that no table shows (:func:`hold_back` left them out), as one Markdown line (none when there are none)."""
    if not held:
        return []
    by_task_name: dict[tuple[str, str], list[int]] = defaultdict(list)
    for run in held:
        by_task_name[(run.record["env"], run.name)].append(run.record["seed"])
    runs = "; ".join(f"{name} on {env}, {seed_list(seeds)}" for (env, name), seeds in sorted(by_task_name.items()))
    return [
        f"Each table is on the seeds that {reference} has on its task. Finished but held back until {reference} has "
        f"their seeds: {runs}."
    ]


def sort_names(names: list[str]) -> list[str]:
    """The algorithms in ``ORDER``, the others (variants) alphabetically, and the oracle, the ceiling, last."""
    return sorted(names, key=lambda name: (name == "oracle", ORDER.index(name) if name in ORDER else len(ORDER), name))


def spread(values: np.ndarray) -> float:
    """The sample std across seeds (numpy's default, n, would understate a few seeds' spread); NaN for one seed."""
    return float(values.std(ddof=1)) if len(values) > 1 else float("nan")


def summary(runs: list[Run]) -> dict[str, float]:
    """
    :param runs: the seeds of one algorithm on one task
    :return: mean and sample std (n - 1; NaN for one seed) across seeds of the final return and of the mean of the
        last 5 evaluations, and the wall time per 1k steps
    """
    finals = np.array([run.returns[-1] for run in runs])
    last5 = np.array([run.returns[-5:].mean() for run in runs])
    seconds_per_1k = np.mean([1000 * run.record["seconds"] / run.record["steps"] for run in runs])
    return {
        "final": finals.mean(),
        "final_std": spread(finals),
        "last5": last5.mean(),
        "last5_std": spread(last5),
        "s_per_1k": seconds_per_1k,
    }


def mean_std(mean: float, std: float) -> str:
    """``mean ± std``, or the mean alone when there is no spread to give (one seed)."""
    return f"{mean:.1f}" if np.isnan(std) else f"{mean:.1f} ± {std:.1f}"


def bootstrap_seed(*arrays: np.ndarray) -> int:
    """
    The seed of one row's bootstrap, drawn from the scores it reads: the same runs get the same interval in every
    table of the page, whatever else a table holds and in whatever order its rows are computed.

    :param arrays: the row's scores (one array, or the two of a probability of improvement)
    :return: a seed for NumPy's legacy generators
    """
    digest = hashlib.sha256()
    for array in arrays:
        values = np.ascontiguousarray(array, dtype=np.float64)
        digest.update(repr(values.shape).encode())
        digest.update(values.tobytes())
    return int.from_bytes(digest.digest()[:4], "little")


def row_estimates(
    rows: dict[str, np.ndarray] | dict[str, tuple[np.ndarray, np.ndarray]], func: Any
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """
    rliable's point estimates and 95% stratified-bootstrap intervals, each row bootstrapped on its own, seeded from its
    own scores (:func:`bootstrap_seed`).

    :param rows: per row, its scores (runs x tasks), or the pair of score matrices of a probability of improvement
    :param func: the metric, as ``rliable.library.get_interval_estimates`` takes it
    :return: per row, the point estimates and the (2 x metrics) intervals
    """
    from rliable import library as rly

    points, intervals = {}, {}
    for name, scores in rows.items():
        seed = bootstrap_seed(*(scores if isinstance(scores, tuple) else (scores,)))
        # rliable's stratified bootstraps draw their indices from NumPy's global generator, not from random_state:
        # seed both
        np.random.seed(seed)
        point, interval = rly.get_interval_estimates(
            {name: scores}, func, reps=BOOTSTRAP_REPS, random_state=np.random.RandomState(seed)
        )
        points[name], intervals[name] = point[name], interval[name]
    return points, intervals


def iqm_rows(runs_by_name: dict[str, list[Run]], reference: str = "mvrl") -> list[str]:
    """
    rliable's interquartile mean of the final returns and MVRL's probability of improvement over each other
    algorithm, with 95% stratified-bootstrap intervals; only for algorithms with at least ``MIN_SEEDS`` seeds.

    :param runs_by_name: the runs of one task
    :param reference: the algorithm whose probability of improvement is reported
    :return: Markdown table lines (none when ``reference`` has fewer than ``MIN_SEEDS`` seeds)
    """
    from rliable import metrics

    scores = {
        name: np.array([[run.returns[-1]] for run in runs]) for name, runs in runs_by_name.items() if len(runs) >= MIN_SEEDS
    }
    if reference not in scores:
        return []
    iqm, iqm_ci = row_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]))
    pairs = {f"{reference},{name}": (scores[reference], scores[name]) for name in scores if name != reference}
    improvement, improvement_ci = row_estimates(pairs, lambda x, y: np.array([metrics.probability_of_improvement(x, y)]))
    lines = ["| algorithm | IQM of the final return [95% CI] | P(MVRL > algorithm) [95% CI] |", "|---|---|---|"]
    for name in sort_names(list(scores)):
        key = f"{reference},{name}"
        probability = (
            f"{improvement[key][0]:.2f} [{improvement_ci[key][0, 0]:.2f}, {improvement_ci[key][1, 0]:.2f}]"
            if key in pairs
            else ""
        )
        lines.append(f"| {name} | {iqm[name][0]:.1f} [{iqm_ci[name][0, 0]:.1f}, {iqm_ci[name][1, 0]:.1f}] | {probability} |")
    return lines


def plot_task(title: str, runs_by_name: dict[str, list[Run]], path: Path, reference: tuple[str, float] | None = None) -> None:
    """
    Learning curves: the mean evaluation return across seeds and a band of one std, one line per algorithm.

    :param title: the plot's title
    :param runs_by_name: its runs
    :param path: the PNG to write
    :param reference: a labelled return drawn as a dashed horizontal line (a published figure), or None
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.4, 4.0))
    for name in sort_names(list(runs_by_name)):
        runs = runs_by_name[name]
        length = min(len(run.returns) for run in runs)
        returns = np.stack([run.returns[:length] for run in runs])
        steps = runs[0].timesteps[:length]
        # The band is the tables' ± (the sample std across seeds), none for one seed
        mean = returns.mean(axis=0)
        std = returns.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros_like(mean)
        (line,) = axis.plot(steps, mean, label=f"{name} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
        axis.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    if reference is not None:
        axis.axhline(reference[1], color="gray", linestyle="--", linewidth=1, label=reference[0])
    axis.set(title=title, xlabel="environment steps", ylabel="evaluation return")
    axis.legend(fontsize="small")
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def task_table(runs_by_name: dict[str, list[Run]], oracle: float | None) -> list[str]:
    """
    :param runs_by_name: the runs of one task
    :param oracle: the oracle's final mean on the fully observed original, if it was run
    :return: Markdown table lines
    """
    # Without an oracle run there is no share to give: the column is left out rather than left empty
    share_header = " share of the oracle |" if oracle else ""
    lines = [
        f"| algorithm | seeds | final, mean ± std | mean of the last 5 evaluations | s per 1k steps |{share_header}",
        "|---|---|---|---|---|" + ("---|" if oracle else ""),
    ]
    for name in sort_names(list(runs_by_name)):
        runs = runs_by_name[name]
        row = summary(runs)
        seeds = ", ".join(str(run.record["seed"]) for run in runs)
        share = f" {row['final'] / oracle:.2f} |" if oracle else ""
        lines.append(
            f"| {name} | {seeds} | {mean_std(row['final'], row['final_std'])} | {mean_std(row['last5'], row['last5_std'])} "
            f"| {row['s_per_1k']:.1f} |{share}"
        )
    return lines


def task_section(
    heading: str,
    title: str,
    runs_by_name: dict[str, list[Run]],
    oracle: list[Run],
    image: Path,
    ratios: dict[tuple[str, str], list[float]] | None = None,
) -> list[str]:
    """
    One task's table, rliable's rows (with 5 or more seeds) and learning-curve plot.

    :param heading: the Markdown heading, ``#`` included
    :param title: the plot's title and alternative text
    :param runs_by_name: its runs, the oracle's excluded
    :param oracle: the oracle's runs on the fully observed original, on the seeds that MVRL has on the task
        (:func:`normalising_oracle`; none if it was not run)
    :param image: the PNG to write, beside the page
    :param ratios: the measured throughput ratios (:func:`throughput_ratios`), noted under the table that holds a pair
    :return: Markdown lines
    """
    table_runs = {**runs_by_name, **({"oracle": oracle} if oracle else {})}
    plot_task(title, table_runs, image)
    lines = [heading, "", *task_table(table_runs, summary(oracle)["final"] if oracle else None), ""]
    lines += speed_note(list(table_runs), ratios or {})
    return [*lines, *rliable_lines(table_runs), f"![{title}]({image.name})", ""]


def rliable_lines(runs_by_name: dict[str, list[Run]]) -> list[str]:
    """
    One task's rliable rows (:func:`iqm_rows`) and the note on what they leave out (:func:`rliable_note`).

    :param runs_by_name: the runs of one task, the oracle's included
    :return: Markdown lines, each block followed by a blank line (none when there is nothing to say)
    """
    rows, note = iqm_rows(runs_by_name), rliable_note(runs_by_name)
    # A line right under a table would be read as one more row of it: a blank line between them
    rliable = [*rows, *([""] if rows and note else []), *note]
    return [*rliable, *([""] if rliable else [])]


def and_list(names: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return " and ".join(filter(None, [", ".join(names[:-1]), names[-1]]))


def seeds_text(count: int) -> str:
    """``1 seed``, ``3 seeds``."""
    return f"{count} seed{'' if count == 1 else 's'}"


def seed_list(seeds: list[int] | set[int]) -> str:
    """``seed 4``, ``seeds 4, 5``."""
    return f"seed{'' if len(seeds) == 1 else 's'} {', '.join(map(str, sorted(seeds)))}"


def rliable_note(runs_by_name: dict[str, list[Run]], reference: str = "mvrl") -> list[str]:
    """
    What :func:`iqm_rows` leaves out of one task's rliable rows for want of seeds, so that no table is missing unsaid.

    :param runs_by_name: the runs of one task
    :param reference: the algorithm whose probability of improvement is reported
    :return: one Markdown line, or none when nothing is left out (or there is no ``reference`` run)
    """
    short = {name: len(runs) for name, runs in runs_by_name.items() if len(runs) < MIN_SEEDS}
    if reference not in runs_by_name or not short:
        return []
    if reference in short:
        return [
            f"rliable's IQM and P(MVRL > algorithm) wait for {MIN_SEEDS} seeds of {reference}, which has "
            f"{seeds_text(short[reference])} here."
        ]
    left_out = ", ".join(f"{name} ({seeds_text(short[name])})" for name in sort_names(list(short)))
    return [f"Left out of rliable's rows, with fewer than {MIN_SEEDS} seeds: {left_out}."]


def aggregate_scores(
    tasks: dict[str, dict[str, list[Run]]], min_seeds: int = MIN_SEEDS
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """
    rliable's score matrices across tasks: each run's final return divided by the mean final return of the oracle
    on its task (over the oracle's seeds that ``tasks`` holds, as the tables' share of the oracle).

    :param tasks: per task, its runs by algorithm, the oracle's (the normaliser) as ``oracle``
    :param min_seeds: the fewest seeds an algorithm needs on every task to enter
    :return: per algorithm with ``min_seeds`` seeds or more on every task, its normalised final returns as a
        (seeds x tasks) matrix, on the seeds it has on all the tasks, in seed order and in the order of ``tasks``;
        and per algorithm left out, why
    """
    names = sort_names(list({name for named in tasks.values() for name in named if named[name]}))
    normalisers = {}
    for task, named in tasks.items():
        if named.get("oracle"):
            normalisers[task] = summary(named["oracle"])["final"]
            if normalisers[task] <= 0:
                raise ValueError(f"the oracle's mean final return on {task} is {normalisers[task]}: no scale to divide by")
    scores: dict[str, np.ndarray] = {}
    left_out: dict[str, str] = {}
    for name in names:
        counts = {task: len(named.get(name, [])) for task, named in tasks.items()}
        short = [
            f"{count} of {min_seeds} seeds on {task}" if count else f"no run on {task}"
            for task, count in counts.items()
            if count < min_seeds
        ]
        seeds = sorted(set.intersection(*({run.record["seed"] for run in named.get(name, [])} for named in tasks.values())))
        if len(short) == len(tasks) > 1 and len(set(counts.values())) == 1:
            short = [f"{counts[next(iter(tasks))]} of {min_seeds} seeds on every task"]
        if not short and len(seeds) < min_seeds:
            short = [f"{len(seeds)} of {min_seeds} seeds common to every task"]
        if short:
            left_out[name] = ", ".join(short)
            continue
        finals = {
            task: {run.record["seed"]: run.returns[-1] / normalisers[task] for run in named[name]}
            for task, named in tasks.items()
        }
        scores[name] = np.array([[finals[task][seed] for task in tasks] for seed in seeds])
    return scores, left_out


# rliable's aggregate metrics, in the order aggregate_estimates gives them
AGGREGATE_METRICS = ("IQM", "mean", "optimality gap")


def aggregate_estimates(
    scores: dict[str, np.ndarray], reference: str = "mvrl"
) -> tuple[dict[str, dict[str, tuple[float, float, float]]], dict[str, tuple[float, float, float]]]:
    """
    rliable's aggregate IQM, mean and optimality gap (below 1, the oracle's level) of each algorithm, and the
    probability that ``reference`` improves on each other one (averaged over tasks), with 95% stratified-bootstrap
    intervals.

    :param scores: normalised scores, (seeds x tasks) per algorithm, as :func:`aggregate_scores` gives them
    :param reference: the algorithm whose probability of improvement is reported
    :return: per algorithm, per metric of ``AGGREGATE_METRICS``, (estimate, CI low, CI high); and per other algorithm,
        P(reference > algorithm) the same way
    """
    from rliable import metrics

    def aggregates(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x), metrics.aggregate_optimality_gap(x, 1.0)])

    names = sort_names(list(scores))
    points, intervals = row_estimates({name: scores[name] for name in names}, aggregates)
    estimates = {
        name: {
            metric: (float(points[name][i]), float(intervals[name][0, i]), float(intervals[name][1, i]))
            for i, metric in enumerate(AGGREGATE_METRICS)
        }
        for name in names
    }
    pairs = {name: (scores[reference], scores[name]) for name in names if name != reference}
    probability, probability_ci = row_estimates(pairs, lambda x, y: np.array([metrics.probability_of_improvement(x, y)]))
    improvement = {
        name: (float(probability[name][0]), float(probability_ci[name][0, 0]), float(probability_ci[name][1, 0]))
        for name in pairs
    }
    return estimates, improvement


def interval(estimate: tuple[float, float, float]) -> str:
    """``estimate [low, high]``, two decimals."""
    return f"{estimate[0]:.2f} [{estimate[1]:.2f}, {estimate[2]:.2f}]"


def aggregate_table(
    scores: dict[str, np.ndarray],
    estimates: dict[str, dict[str, tuple[float, float, float]]],
    improvement: dict[str, tuple[float, float, float]],
) -> list[str]:
    """
    :param scores: the normalised scores, for the seeds of each algorithm
    :param estimates: :func:`aggregate_estimates`' metrics
    :param improvement: :func:`aggregate_estimates`' probabilities of improvement
    :return: Markdown table lines
    """
    lines = [
        "| algorithm | seeds per task | IQM [95% CI] | mean [95% CI] | optimality gap [95% CI] "
        "| P(MVRL > algorithm) [95% CI] |",
        "|---|---|---|---|---|---|",
    ]
    for name in sort_names(list(scores)):
        cells = " | ".join(interval(estimates[name][metric]) for metric in AGGREGATE_METRICS)
        probability = interval(improvement[name]) if name in improvement else ""
        lines.append(f"| {name} | {len(scores[name])} | {cells} | {probability} |")
    return lines


def palette(names: list[str]) -> dict[str, tuple[float, float, float]]:
    """One colour per algorithm for rliable's plots, each algorithm of ``ORDER`` the same in every plot."""
    import seaborn as sns

    everyone = sort_names(list(dict.fromkeys([*ORDER, *names])))
    colors = dict(zip(everyone, sns.color_palette("colorblind", n_colors=len(everyone)), strict=True))
    return {name: colors[name] for name in names}


def score_distribution(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """
    rliable's default performance profile (``library.score_distributions``), the fraction of all runs above each
    threshold, in one array operation instead of one call per threshold.

    :param scores: normalised scores, (seeds x tasks)
    :param taus: the thresholds
    :return: the fraction of scores above each of them
    """
    return (scores.reshape(-1, 1) > np.asarray(taus)).mean(axis=0)


def plot_profiles(title: str, scores: dict[str, np.ndarray], path: Path) -> None:
    """
    rliable's performance profiles: the share of all runs (every seed on every task) whose normalised final return
    is above each threshold, with 95% stratified-bootstrap bands.

    :param title: the plot's title
    :param scores: normalised scores, (seeds x tasks) per algorithm
    :param path: the PNG to write
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import plot_utils

    names = sort_names(list(scores))
    # From 0 to the best score, rounded up to a half, and at least to the oracle's level
    top = max(1.0, float(np.ceil(2 * max(scores[name].max() for name in names)) / 2))
    taus = np.linspace(0.0, top, 101)
    # create_performance_profile takes no random state: its bootstraps draw from NumPy's global generator alone
    np.random.seed(0)
    profiles, profile_cis = rly.create_performance_profile(
        {name: scores[name] for name in names}, taus, custom_profile_func=score_distribution, reps=BOOTSTRAP_REPS
    )
    figure, axis = plt.subplots(figsize=(6.4, 4.0))
    plot_utils.plot_performance_profiles(
        profiles,
        taus,
        performance_profile_cis=profile_cis,
        colors=palette(names),
        xlabel=r"normalised final return $\tau$ (1: the oracle's mean)",
        ylabel=r"fraction of runs above $\tau$",
        labelsize="medium",
        ticklabelsize="medium",
        legend=True,
        legendsize="small",
        ax=axis,
    )
    axis.axvline(1.0, color="grey", linestyle=":", linewidth=1)
    axis.set_title(title, fontsize="medium")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def plot_improvement(
    title: str, improvement: dict[str, tuple[float, float, float]], path: Path, reference: str = "mvrl"
) -> None:
    """
    rliable's probability-of-improvement plot: P(reference > algorithm) and its 95% interval, one bar per algorithm.

    :param title: the plot's title
    :param improvement: :func:`aggregate_estimates`' probabilities of improvement
    :param path: the PNG to write
    :param reference: the algorithm they are of
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    # rliable draws the first pair at the bottom: the tables' order, from the top
    names = sort_names(list(improvement))[::-1]
    colors = palette([reference, *names])
    figure, axis = plt.subplots(figsize=(6.4, 1.2 + 0.5 * len(names)))
    plot_utils.plot_probability_of_improvement(
        {f"{reference},{name}": improvement[name][0] for name in names},
        {f"{reference},{name}": np.array(improvement[name][1:]) for name in names},
        ax=axis,
        colors=[colors[name] for name in names],
        xticks=[0.0, 0.25, 0.5, 0.75, 1.0],
        xlabel=f"P({reference} > algorithm)",
        left_ylabel="",
        right_ylabel="",
        labelsize="medium",
        ticklabelsize="medium",
    )
    axis.set_xlim(0.0, 1.0)
    axis.axvline(0.5, color="grey", linestyle=":", linewidth=1)
    axis.set_title(title, fontsize="medium")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def first_step_at(run: Run, threshold: float) -> float:
    """
    :param run: one seed's run
    :param threshold: a return
    :return: the steps of its first evaluation whose mean return is at or above ``threshold``; inf if none is
    """
    reached = np.flatnonzero(run.returns >= threshold)
    return float(run.timesteps[reached[0]]) if len(reached) else float("inf")


def steps_to_share(runs: list[Run], threshold: float) -> tuple[float, int, int]:
    """
    Sample efficiency: when the seeds' evaluation curves first reach ``threshold``.

    :param runs: the seeds of one algorithm on one task
    :param threshold: a return
    :return: the median over seeds of :func:`first_step_at` (inf when the median seed never reaches it: with an even
        number of seeds, when half of them or more never do), how many seeds reach it, and how many at their first
        evaluation
    """
    steps = np.array([first_step_at(run, threshold) for run in runs])
    at_first = sum(step == run.timesteps[0] for step, run in zip(steps, runs, strict=True))
    return float(np.median(steps)), int(np.isfinite(steps).sum()), int(at_first)


def sample_efficiency_table(tasks: dict[str, dict[str, list[Run]]], share: float = SHARE) -> list[str]:
    """
    The steps at which each algorithm first reaches ``share`` of the oracle's mean final return, per task.

    :param tasks: per task, its runs by algorithm, the oracle's as ``oracle``
    :param share: the share of the oracle's mean final return
    :return: Markdown table lines
    """
    thresholds = {task: share * summary(named["oracle"])["final"] for task, named in tasks.items() if named.get("oracle")}
    names = sort_names(list({name for named in tasks.values() for name in named if named[name]}))

    def cell(task: str, runs: list[Run]) -> str:
        if task not in thresholds:
            return "no oracle run"
        if not runs:
            return "no run"
        median, reached, at_first = steps_to_share(runs, thresholds[task])
        steps = "not reached" if np.isinf(median) else f"{median:,.0f}"
        first = f"; {at_first} at the first evaluation" if at_first else ""
        return f"{steps} ({reached} of {seeds_text(len(runs))}{first})"

    percent = f"{100 * share:.0f}%"
    lines = [
        f"| steps to {percent} of the oracle's final return | {' | '.join(tasks)} |",
        "|---|" + "---|" * len(tasks),
        f"| the return, {percent} of the oracle's mean | "
        + " | ".join(f"{thresholds[task]:.1f}" if task in thresholds else "no oracle run" for task in tasks)
        + " |",
    ]
    for name in names:
        lines.append(f"| {name} | {' | '.join(cell(task, named.get(name, [])) for task, named in tasks.items())} |")
    return lines


def aggregate_section(
    tasks: dict[str, dict[str, list[Run]]],
    profile: Path,
    improvement_plot: Path,
    what: str,
    steps_intro: list[str],
    reference: str = "mvrl",
) -> list[str]:
    """
    rliable's aggregates across tasks, with their two plots, and the steps to a share of the oracle's return.

    :param tasks: per task, its runs by algorithm, the normalising oracle's as ``oracle``
    :param profile: the performance-profile PNG to write, beside the page
    :param improvement_plot: the probability-of-improvement PNG to write, beside the page
    :param what: the tasks in words, for the plots' titles and alternative texts
    :param steps_intro: the Markdown lines that introduce the table of steps to a share of the oracle's return
    :param reference: the algorithm whose probability of improvement is reported
    :return: Markdown lines
    """
    scores, left_out = aggregate_scores(tasks)
    lines = []
    if reference not in scores or "oracle" not in scores:
        lines += [
            f"No aggregate yet: it waits for {MIN_SEEDS} seeds of {reference} and of the oracle (the normaliser) on every "
            "task.",
            "",
        ]
    else:
        estimates, improvement = aggregate_estimates(scores, reference)
        seeds = sorted({len(matrix) for matrix in scores.values()})
        title = f"{what}, {'/'.join(map(str, seeds))} seeds per task"
        plot_profiles(title, scores, profile)
        plot_improvement(title, improvement, improvement_plot, reference)
        lines += [*aggregate_table(scores, estimates, improvement), ""]
        lines += [f"![{what}: performance profiles]({profile.name})", ""]
        lines += [f"![{what}: probability of improvement]({improvement_plot.name})", ""]
    if left_out:
        # The algorithms left out for the same reason, together
        by_reason: dict[str, list[str]] = defaultdict(list)
        for name, why in left_out.items():
            by_reason[why].append(name)
        reasons = "; ".join(f"{and_list(names)} ({why})" for why, names in by_reason.items())
        lines += [f"Left out, with fewer than {MIN_SEEDS} seeds on a task: {reasons}.", ""]
    return [*lines, *steps_intro, "", *sample_efficiency_table(tasks), ""]


def throughput_ratios(results: Path) -> dict[tuple[str, str], list[float]]:
    """
    The training throughput of each pair of ``SPEED_PAIRS``, ours over SB3's, as ``benchmarks/throughput.py`` measured
    it side by side in one process: its runs at the default settings, 1 torch thread and 1 env, at a recorded commit.

    :param results: the results root, whose ``throughput.jsonl`` holds the measurements (none: no ratios)
    :return: per pair, the ratios of those runs, in the file's order (pairs without a run left out)
    """
    path = results / "throughput.jsonl"
    ratios: dict[tuple[str, str], list[float]] = {}
    if not path.exists():
        return ratios
    for line in path.read_text().splitlines():
        record = json.loads(line)
        # Runs with other settings, or before the code was a commit of its own ("before history_chunk_size"), measure
        # something else
        if record.get("mvrl_kwargs") or record["threads"] != 1 or record.get("n_envs", 1) != 1:
            continue
        if not re.fullmatch(r"[0-9a-f]{7,40}", str(record.get("code", ""))):
            continue
        for ours, theirs in SPEED_PAIRS:
            ratio = record.get(f"throughput_ratio_{ours}_over_{theirs}")
            if ratio is not None:
                ratios.setdefault((ours, theirs), []).append(float(ratio))
    return ratios


def ratio_range(values: list[float]) -> str:
    """``0.71 to 0.79``, or one figure when every run gave it."""
    low, high = f"{min(values):.2f}", f"{max(values):.2f}"
    return low if low == high else f"{low} to {high}"


def speed_lines(ratios: dict[tuple[str, str], list[float]]) -> list[str]:
    """
    The measured throughput ratios, for the page's introduction.

    :param ratios: :func:`throughput_ratios`
    :return: Markdown lines (none without a measurement)
    """
    if not ratios:
        return []
    pairs = and_list(
        [
            f"{ours} at {ratio_range(values)} of {theirs}'s ({len(values)} run{'s' if len(values) > 1 else ''})"
            for (ours, theirs), values in ratios.items()
        ]
    )
    return [
        "The speed of an algorithm against another is measured side by side in one process, in alternating chunks of",
        "steps, so that the machine's load hits both alike (`python benchmarks/throughput.py --threads 1`, with `--sac`",
        "for mvsac; HalfCheetah-v5, 1 torch thread, 1 env, the defaults of each run's commit;",
        "`benchmarks/results/throughput.jsonl`):",
        f"training throughput of {pairs}.",
    ]


def speed_note(names: list[str], ratios: dict[tuple[str, str], list[float]]) -> list[str]:
    """
    The measured throughput ratios of the pairs that a table holds, to read its wall times by.

    :param names: the algorithms of the table
    :param ratios: :func:`throughput_ratios`
    :return: Markdown lines, a blank line after them (none when the table holds no measured pair)
    """
    held = [(pair, values) for pair, values in ratios.items() if set(pair) <= set(names)]
    if not held:
        return []
    measured = and_list([f"{ours} at {ratio_range(values)} of {theirs}'s" for (ours, theirs), values in held])
    return [
        f"Training throughput, measured side by side in one process (the introduction): {measured}.",
        "The s per 1k steps above are each run's own sitting's, beside other jobs: they compare no algorithm's cost with",
        "another's.",
        "",
    ]


def provenance(runs: list[Run]) -> list[str]:
    """The machines, threads, commits and dates of the runs, as one Markdown line each."""
    records = [run.record for run in runs]
    dates = sorted(record["date"][:10] for record in records)
    return [
        f"- machines: {', '.join(sorted({record['machine'] for record in records}))}",
        f"- torch threads per run: {', '.join(str(t) for t in sorted({record['threads'] for record in records}))}",
        f"- commits: {', '.join(sorted({record['commit'] for record in records}))}",
        f"- dates: {dates[0]} to {dates[-1]}",
    ]


# The explanation of the aggregates across tasks, on the page
AGGREGATE_INTRO = [
    "The score of a run: its final return divided by the oracle's mean final return on the task (TD3 on its fully observed",
    "original at the same budget, on the seeds that MVRL has on the task, as the share column above): 1 is the",
    "oracle's level, which is TD3's at this budget and not the task's ceiling, so a score can be above 1. rliable's",
    "aggregates over every run on every task: the IQM (the mean of the middle half of the scores), the mean, and the",
    "optimality gap (the mean shortfall below 1, each score clipped at 1; lower is better), and P(MVRL > algorithm), the",
    "probability that a run of MVRL ends above a run of the other on the same task, averaged over the tasks; 95%",
    f"stratified-bootstrap intervals, {BOOTSTRAP_REPS} replications. An algorithm enters with {MIN_SEEDS} seeds or more",
    "on every task, on the seeds it has on all of them; with fewer it is left out, and there is no aggregate without",
    f"{MIN_SEEDS} seeds of MVRL and of the oracle: figures from 3 seeds are not given in its place. The performance",
    "profile is the fraction of all runs above each normalised return.",
]
# The explanation of the steps to a share of the oracle's return, on the page
STEPS_INTRO = [
    f"Sample efficiency, on every seed present ({MIN_SEEDS} or not): the steps at which a seed's evaluation return",
    f"(the mean over its 10 episodes) first reaches {100 * SHARE:.0f}% of the oracle's mean final return on the task,",
    'the median of that over the seeds ("not reached" when the median seed never gets there: with an even number',
    "of seeds, when half of them or more never do), and how many seeds reach it at all. Evaluations before learning",
    "starts count too: where a seed is already above the line at its first evaluation, the cell says so, and the",
    "steps there measure no learning. The oracle's row is its own runs, on the fully observed original.",
]


def aggregate_images(docs: Path, prefix: str, steps: int) -> tuple[Path, Path]:
    """
    :param docs: the folder of the page
    :param prefix: ``partial`` or ``no_regret``
    :param steps: the budget
    :return: the performance-profile and probability-of-improvement PNGs of one aggregate
    """
    stem = f"benchmarks_{prefix}_{steps // 1000}k" if steps % 1000 == 0 else f"benchmarks_{prefix}_{steps}"
    return docs / f"{stem}_profile.png", docs / f"{stem}_improvement.png"


def benchmarks_page(results: Path, docs: Path) -> str:
    """
    The benchmark page's results section, with its plots written beside the page.

    :param results: the results root
    :param docs: the folder of the page and its PNGs
    :return: Markdown
    """
    # results/<algo>/<env>_<seed>/: the suites' own runs; results/<suite>/<variant>/...: ablations, tuning, ...
    main_runs = load_runs(results)
    ablation_runs = load_runs(results / "ablation") if (results / "ablation").is_dir() else []
    lines = [
        "<!-- Written by benchmarks/report.py from benchmarks/results/ alone: edit the script, not this section. -->",
        "",
        "Every run is `python train.py --algo ALGO --env ENV --seed SEED` with `hyperparams/ALGO.yml`, launched by",
        "`python benchmarks/run.py SUITE`, and evaluated by the RL Zoo: deterministic, every 5k steps, 10 episodes on a",
        "separate env. `oracle` is TD3 on the fully observed original of the task; a share is a final mean divided",
        "by the oracle's, both on the seeds that mvrl has on the task. A ± is the sample standard deviation across",
        "seeds (n - 1), none for one seed. The mean of the last 5 evaluations counts those before learning starts too",
        "(at 30k steps, the one at 10k). Each folder under `benchmarks/results/` holds a run's `evaluations.npz`,",
        "`config.yml` and `run.json` (commit, machine, threads, wall time); `python benchmarks/report.py benchmarks`",
        "rebuilds this section.",
        "`mvrl` is MVRL with its defaults, which do not cluster; `mvrl_clustering` turns the paper's clustering on",
        "with the two settings it passes to `train.py`: `cluster_sample_ratio=0.15` and `cluster_freq` a tenth of",
        "the budget.",
        "The wall time per 1k steps is each run's own, with the other jobs that `run.py --jobs` ran beside it on the",
        "same machine, on the day it ran: it is no timing of one algorithm alone, and algorithms whose runs ran in",
        "other sittings are not compared by it.",
        f"Every interval is a 95% stratified-bootstrap interval ({BOOTSTRAP_REPS} replications), each row's bootstrap",
        "seeded from the runs it reads: the same runs get the same interval in every table.",
    ]
    ratios = throughput_ratios(results)
    lines += [*speed_lines(ratios), ""]
    if not main_runs:
        return "\n".join([*lines, "No suite has been run yet.", ""])
    everything = by_task(main_runs)
    groups, held = hold_back(everything)
    # An ablation's variants are compared with the suite's mvrl on the same task: held to its seeds too
    ablation_groups, ablation_held = hold_back(by_task(ablation_runs), seeds_from=groups)
    held += ablation_held
    ablation_shown = [run for named in ablation_groups.values() for runs in named.values() for run in runs]
    partial_steps = sorted({steps for env, steps in groups if env in PARTIAL_TASKS})
    # The normaliser of each partially observed task (in its table or in the aggregate) and ablation task, which may
    # hold oracle runs that the original's own table holds back
    normalised = {key for key in groups if key[0] != base_env_id(key[0])} | set(ablation_groups)
    normalised |= {(env, steps) for env in PARTIAL_TASKS for steps in partial_steps}
    oracles = {(env, steps): normalising_oracle(env, steps, everything, groups) for env, steps in normalised}
    shown = [run for named in groups.values() for runs in named.values() for run in runs]
    # By identity: a Run's fields are arrays, which == compares element-wise
    normalisers = {id(run): run for runs in oracles.values() for run in runs}
    shown_ids = {id(run) for run in shown}
    shown += [run for run_id, run in normalisers.items() if run_id not in shown_ids]
    held = [run for run in held if id(run) not in normalisers]
    lines += [*provenance(shown + ablation_shown), "", *held_back_line(held), *([""] if held else [])]
    for (env, steps), named in sorted(groups.items()):
        if env == base_env_id(env):
            continue
        oracle = oracles[(env, steps)]
        lines += task_section(f"### {env}, {steps:,} steps", env, named, oracle, docs / f"benchmarks_{env}.png", ratios)
    for steps in partial_steps:
        tasks = {env: {**groups.get((env, steps), {}), "oracle": oracles[(env, steps)]} for env in PARTIAL_TASKS}
        heading = f"### Across the partially observed tasks, {steps:,} steps"
        lines += [heading, "", f"The three tasks together: {and_list(list(PARTIAL_TASKS))}.", *AGGREGATE_INTRO, ""]
        what = f"Partially observed tasks, {steps // 1000:,}k steps"
        lines += aggregate_section(tasks, *aggregate_images(docs, "partial", steps), what, STEPS_INTRO)
    no_regret = {
        key: named for key, named in groups.items() if key[0] == base_env_id(key[0]) and set(NO_REGRET_PAIR) <= set(named)
    }
    if no_regret:
        intro = "TD3 (`oracle`) and MVRL on the same budget, and MVSAC beside SAC where the suite runs them."
        lines += ["### No regret: MVRL on the fully observed originals", "", intro, ""]
        for (env, steps), named in sorted(no_regret.items()):
            table = task_table(named, summary(named["oracle"])["final"])
            lines += [f"#### {env}, {steps:,} steps", "", *table, "", *speed_note(list(named), ratios), *rliable_lines(named)]
        for steps in sorted({steps for _, steps in no_regret}):
            originals = [base_env_id(env) for env in PARTIAL_TASKS]
            # The no-regret pairs alone: MVSAC and SAC run on one original only, and enter no aggregate across them
            tasks = {
                env: {name: runs for name, runs in groups.get((env, steps), {}).items() if name in NO_REGRET_PAIR}
                for env in originals
            }
            intro = f"MVRL against the oracle on {and_list(originals)}, each run's final return normalised the same way."
            lines += [f"#### Across the fully observed originals, {steps:,} steps", "", intro, ""]
            what = f"Fully observed originals, {steps // 1000:,}k steps"
            steps_intro = [
                f"The steps to {100 * SHARE:.0f}% of the oracle's final return, as for the partially observed tasks:"
            ]
            lines += aggregate_section(tasks, *aggregate_images(docs, "no_regret", steps), what, steps_intro)
    if any("mvsac" in named for named in groups.values()):
        lines += mvsac_goals(groups)
    if ablation_shown:
        intro = "MVRL with each view off in turn and with clustering on, beside the default and the oracle."
        lines += ["### Ablations", "", intro, ""]
        for (env, steps), named in sorted(ablation_groups.items()):
            suite_runs = groups.get((env, steps), {})
            references = {name: suite_runs[name] for name in ABLATION_REFERENCES if name in suite_runs}
            oracle = oracles[(env, steps)]
            image = docs / f"benchmarks_ablation_{env}.png"
            heading, title = f"#### {env}, {steps:,} steps", f"{env}: ablations"
            lines += task_section(heading, title, {**references, **named}, oracle, image)
    return "\n".join(lines)


@dataclass(frozen=True)
class Goal:
    """
    One of MVSAC's benchmark goals, on the mean final returns of one task's table.

    :param env: the task
    :param steps: its budget
    :param text: the goal in words
    :param minimum: the least that the measure may be: the final mean itself, or its ratio to ``better_of``'s
    :param better_of: the algorithms whose best final mean the final mean is divided by (none: the final mean)
    :param above: the algorithms whose final mean it has to be above as well
    """

    env: str
    steps: int
    text: str
    minimum: float
    better_of: tuple[str, ...] = ()
    above: tuple[str, ...] = ()

    @property
    def compared(self) -> tuple[str, ...]:
        """The algorithms it is judged against."""
        return (*self.better_of, *self.above)

    @property
    def measure(self) -> str:
        """The measure in words."""
        if len(self.better_of) > 1:
            return f"final / the better of {and_list(list(self.better_of))}"
        return f"final / {self.better_of[0]}'s" if self.better_of else "final"

    def value(self, means: dict[str, float], name: str) -> float:
        """The measure of ``name``, from the final means of the task's algorithms."""
        return means[name] / max(means[other] for other in self.better_of) if self.better_of else means[name]

    def text_of(self, means: dict[str, float], name: str) -> str:
        """
        The measure of ``name`` as the table gives it: a ratio to two decimals, a return to one, and more where those
        would round it onto the goal's minimum and hide which side of it the measure is (0.895 is not 0.90).
        """
        value, digits = self.value(means, name), 2 if self.better_of else 1
        while float(f"{value:.{digits}f}") == self.minimum and value != self.minimum and digits < 6:
            digits += 1
        return f"{value:.{digits}f}"

    def met(self, means: dict[str, float], name: str) -> bool:
        """Whether ``name`` meets the goal."""
        return self.value(means, name) >= self.minimum and all(means[name] > means[other] for other in self.above)


# MVSAC's goals, from its issue: the quick suite's task, the three partially observed tasks and the no-regret check
MVSAC_GOALS = (
    Goal("PendulumNoVel-v1", 30_000, "mean final of at least -150", -150.0),
    *(
        Goal(
            env,
            100_000,
            "at least 1.2 x the better of td3 and sac, and above td3_history",
            1.2,
            ("td3", "sac"),
            ("td3_history",),
        )
        for env in PARTIAL_TASKS
    ),
    Goal("HalfCheetah-v5", 100_000, "within 10% of sac", 0.9, ("sac",)),
)


def mvsac_goals(groups: dict[tuple[str, int], dict[str, list[Run]]]) -> list[str]:
    """
    MVSAC's goals, each marked met or not once MVSAC has every seed that its task's table has for MVRL and for the
    algorithms the goal compares with; MVRL's figure on the same measure beside it.

    :param groups: runs by task, then by name, as the tables show them (:func:`hold_back`)
    :return: Markdown lines
    """
    lines = [
        "### MVSAC's goals",
        "",
        "Each goal on the mean final returns of its task's table above, judged when mvsac has every seed that the table",
        "has for mvrl and for the algorithms the goal compares with; mvrl's figure on the same measure beside it.",
        "",
        "| task | goal | measure | mvsac | met | mvrl |",
        "|---|---|---|---|---|---|",
    ]
    for goal in MVSAC_GOALS:
        named = groups.get((goal.env, goal.steps), {})
        missing = [name for name in ("mvsac", *goal.compared) if name not in named]
        if missing:
            lines.append(f"| {goal.env} | {goal.text} | {goal.measure} | | waiting for {and_list(missing)} | |")
            continue
        means = {name: summary(runs)["final"] for name, runs in named.items()}
        seeds = {name: {run.record["seed"] for run in runs} for name, runs in named.items()}
        needed = set().union(*(seeds[name] for name in (*goal.compared, "mvrl") if name in seeds))
        short = sorted(needed - seeds["mvsac"])
        met = "yes" if goal.met(means, "mvsac") else "no"
        verdict = f"waiting for mvsac's {seed_list(short)}" if short else met
        mvsac = f"{goal.text_of(means, 'mvsac')} ({seeds_text(len(seeds['mvsac']))})"
        mvrl = f"{goal.text_of(means, 'mvrl')} ({'met' if goal.met(means, 'mvrl') else 'not met'})" if "mvrl" in means else ""
        lines.append(f"| {goal.env} | {goal.text} | {goal.measure} | {mvsac} | {verdict} | {mvrl} |")
    return [*lines, ""]


def tuning_table(results: Path) -> str:
    """
    The tuning runs: final return per seed, their mean, and the mean of the last 5 evaluations, per variant.

    :param results: the results root
    :return: Markdown
    """
    lines = []
    tables: dict[tuple[str, int, str], dict[str, list[Run]]] = {}
    for (env, steps), named in sorted(by_task(load_runs(results / "tuning")).items()):
        for name, runs in named.items():
            # MVSAC's variants in a table of their own; TD3's stay beside MVRL's, as their reference
            algo = "MVSAC" if runs[0].record["algo"] == "mvsac" else ""
            tables.setdefault((env, steps, algo), {})[name] = runs
    for (env, steps, algo), named in tables.items():
        # Variants ran on different numbers of seeds: they are ranked on the seeds they all have
        common = sorted(set.intersection(*({run.record["seed"] for run in runs} for runs in named.values())))
        # With no seed that every variant has, each is ranked on its own seeds
        common_final = {
            name: float(np.mean([run.returns[-1] for run in runs if not common or run.record["seed"] in common]))
            for name, runs in named.items()
        }
        ranking = (
            f"the seeds every variant has ({', '.join(map(str, common))})"
            if common
            else "each variant's own seeds (no seed is common to all)"
        )
        lines += [
            f"{env}{', ' + algo if algo else ''}, {steps:,} steps, ranked by the final return over {ranking}:",
            "",
            "| variant | settings passed | commit | final return per seed | final, mean over those seeds | final, mean "
            "| mean of the last 5 evaluations |",
            "|---|---|---|---|---|---|---|",
        ]
        for name in sorted(named, key=lambda name: -common_final[name]):
            runs = named[name]
            row = summary(runs)
            # Records of one variant may name its settings differently (defaults made explicit later): all are shown
            recorded = dict.fromkeys(json.dumps(run.record["hyperparams"]) for run in runs)
            settings = " or ".join(f"`{text}`" for text in recorded).replace("|", "/")
            per_seed = ", ".join(f"{run.record['seed']}: {run.returns[-1]:.0f}" for run in runs)
            commits = ", ".join(sorted({run.record["commit"] for run in runs}))
            lines.append(
                f"| {name} | {settings} | {commits} | {per_seed} | {common_final[name]:.0f} | {row['final']:.0f} "
                f"| {row['last5']:.0f} |"
            )
        lines.append("")
    return "\n".join(lines)


# The n-step rule of docs/design.md: n_steps=3 replaces the default only if it is better by this share of the default's
# |mean| (the mean over the seeds of the mean of the last 5 evaluations) and better on this many of the seeds
NSTEP_MARGIN = 0.1
NSTEP_MIN_WINS = 4
NSTEP_SEEDS = (10, 11, 12, 13, 14)


def nstep_verdict(results: Path) -> str:
    """
    The n-step measurement (``tuning/pendulum_nstep1`` against ``tuning/pendulum_nstep3``) and its rule's verdict.

    :param results: the results root
    :return: Markdown for docs/design.md's ``nstep`` markers
    """
    runs = {n: {r.record["seed"]: r for r in load_runs(results / "tuning") if r.name == f"pendulum_nstep{n}"} for n in (1, 3)}
    missing = {n: sorted(set(NSTEP_SEEDS) - set(by_seed)) for n, by_seed in runs.items() if set(NSTEP_SEEDS) - set(by_seed)}
    if missing:
        waiting = "; ".join(f"n_steps={n} seeds {', '.join(map(str, seeds))}" for n, seeds in missing.items())
        return f"Not judged yet: waiting for {waiting}."
    last5 = {n: np.array([runs[n][seed].returns[-5:].mean() for seed in NSTEP_SEEDS]) for n in (1, 3)}
    finals = {n: np.array([runs[n][seed].returns[-1] for seed in NSTEP_SEEDS]) for n in (1, 3)}
    wins = int((last5[3] > last5[1]).sum())
    better = last5[3].mean() > last5[1].mean() + NSTEP_MARGIN * abs(last5[1].mean())
    verdict = (
        "met: n_steps=3 would become the default" if better and wins >= NSTEP_MIN_WINS else "not met: the default stays 1"
    )
    commits = ", ".join(sorted({run.record["commit"] for by_seed in runs.values() for run in by_seed.values()}))
    lines = [
        "| n_steps | mean of the last 5 evaluations, per seed (10 to 14) | mean | final return, mean ± std |",
        "|---|---|---|---|",
    ]
    for n in (1, 3):
        per_seed = ", ".join(f"{value:.1f}" for value in last5[n])
        lines.append(f"| {n} | {per_seed} | {last5[n].mean():.1f} | {mean_std(finals[n].mean(), spread(finals[n]))} |")
    lines += [
        "",
        f"n_steps=3 against 1: {last5[3].mean() - last5[1].mean():+.1f} on the mean ({NSTEP_MARGIN:.0%} of |mean| is "
        f"{NSTEP_MARGIN * abs(last5[1].mean()):.1f}), higher on {wins} of {len(NSTEP_SEEDS)} seeds. The rule: **{verdict}**. "
        f"Runs at {commits}, 30k steps, 1 torch thread each.",
    ]
    return "\n".join(lines) + "\n"


def replace_between(path: Path, marker: str, content: str) -> None:
    """
    Replace the text between ``<!-- marker:begin -->`` and ``<!-- marker:end -->`` in ``path``.

    :param path: a Markdown file
    :param marker: the marker's name
    :param content: the new text
    """
    text = path.read_text()
    begin, end = f"<!-- {marker}:begin -->", f"<!-- {marker}:end -->"
    if begin not in text or end not in text:
        raise ValueError(f"{path} has no {begin} ... {end} markers")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    path.write_text(f"{head}{begin}\n{content}\n{end}{tail}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("report", choices=["benchmarks", "tuning", "long"])
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--docs", type=Path, default=DOCS)
    args = parser.parse_args()
    if args.report == "tuning":
        replace_between(args.docs / "design.md", "tuning", tuning_table(args.results))
        replace_between(args.docs / "design.md", "nstep", nstep_verdict(args.results))
    elif args.report == "long":
        from report_long import long_section

        replace_between(args.docs / "benchmarks.md", "long", long_section(args.results / "long", args.docs))
    else:
        replace_between(args.docs / "benchmarks.md", "report", benchmarks_page(args.results, args.docs))


if __name__ == "__main__":
    main()
