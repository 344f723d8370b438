"""
Rebuild the benchmark report from the results files of ``benchmarks/run.py`` alone.

- ``python benchmarks/report.py benchmarks``: the suites' results in ``docs/benchmarks.md``, between its
  ``report:begin`` and ``report:end`` markers, and a learning-curve PNG per task and per ablated task beside it, from
  the ``quick``, ``mujoco`` and ``ablation`` results (``results/<algo>/<env>_<seed>/`` and ``results/ablation/...``).
- ``python benchmarks/report.py tuning``: the tuning table (``results/tuning/...``), written into
  ``docs/design.md`` between its ``tuning:begin`` and ``tuning:end`` markers.
"""

import argparse
import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_mvrl.envs.registration import base_env_id

RESULTS = Path(__file__).resolve().parent / "results"
DOCS = Path(__file__).resolve().parents[1] / "docs"
BASELINES = ("td3", "sac", "td3_history", "ppo_lstm")
# The order of the algorithms in tables and plots
ORDER = ("mvrl", "mvrl_clustering", *BASELINES, "oracle")
# The suites' own MVRL runs that the ablation tables show beside its variants
ABLATION_REFERENCES = ("mvrl", "mvrl_clustering")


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


def iqm_rows(runs_by_name: dict[str, list[Run]], reference: str = "mvrl") -> list[str]:
    """
    rliable's interquartile mean of the final returns and MVRL's probability of improvement over each other
    algorithm, with 95% stratified-bootstrap intervals; only for algorithms with at least 5 seeds.

    :param runs_by_name: the runs of one task
    :param reference: the algorithm whose probability of improvement is reported
    :return: Markdown table lines (none with fewer than 5 seeds)
    """
    from rliable import library as rly
    from rliable import metrics

    scores = {name: np.array([[run.returns[-1]] for run in runs]) for name, runs in runs_by_name.items() if len(runs) >= 5}
    if reference not in scores:
        return []
    rng = np.random.RandomState(0)
    # rliable's stratified bootstraps draw their indices from NumPy's global generator, not from random_state:
    # seed it too, so that the same results files give the same page
    np.random.seed(0)
    iqm, iqm_ci = rly.get_interval_estimates(
        scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=2000, random_state=rng
    )
    pairs = {f"{reference},{name}": (scores[reference], scores[name]) for name in scores if name != reference}
    improvement, improvement_ci = rly.get_interval_estimates(
        pairs, lambda x, y: np.array([metrics.probability_of_improvement(x, y)]), reps=2000, random_state=rng
    )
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


def plot_task(title: str, runs_by_name: dict[str, list[Run]], path: Path) -> None:
    """
    Learning curves: the mean evaluation return across seeds and a band of one std, one line per algorithm.

    :param title: the plot's title
    :param runs_by_name: its runs
    :param path: the PNG to write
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


def task_section(heading: str, title: str, runs_by_name: dict[str, list[Run]], oracle: list[Run], image: Path) -> list[str]:
    """
    One task's table, rliable's rows (with 5 or more seeds) and learning-curve plot.

    :param heading: the Markdown heading, ``#`` included
    :param title: the plot's title and alternative text
    :param runs_by_name: its runs, the oracle's excluded
    :param oracle: the oracle's runs on the fully observed original (none if it was not run)
    :param image: the PNG to write, beside the page
    :return: Markdown lines
    """
    table_runs = {**runs_by_name, **({"oracle": oracle} if oracle else {})}
    plot_task(title, table_runs, image)
    rliable = iqm_rows(table_runs)
    lines = [heading, "", *task_table(table_runs, summary(oracle)["final"] if oracle else None), ""]
    return [*lines, *rliable, *([""] if rliable else []), f"![{title}]({image.name})", ""]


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
        "by the oracle's, each over its own seeds. A ± is the sample standard deviation across seeds (n - 1), none",
        "for one seed. The mean of the last 5 evaluations counts those before learning starts too (at 30k steps, the",
        "one at 10k). Each folder under `benchmarks/results/` holds a run's `evaluations.npz`, `config.yml` and",
        "`run.json` (commit, machine, threads, wall time); `python benchmarks/report.py benchmarks` rebuilds this section.",
        "`mvrl` is MVRL with its defaults, which do not cluster; `mvrl_clustering` turns the paper's clustering on",
        "with the two settings it passes to `train.py`: `cluster_sample_ratio=0.15` and `cluster_freq` a tenth of",
        "the budget.",
        "The wall time per 1k steps is each run's own, with the other jobs that `run.py --jobs` ran beside it on the",
        "same machine: compare it within a table, not as a timing of one algorithm alone.",
        "",
    ]
    if not main_runs:
        return "\n".join([*lines, "No suite has been run yet.", ""])
    lines += [*provenance(main_runs + ablation_runs), ""]
    groups = by_task(main_runs)
    for (env, steps), named in sorted(groups.items()):
        if env == base_env_id(env):
            continue
        oracle = groups.get((base_env_id(env), steps), {}).get("oracle", [])
        lines += task_section(f"### {env}, {steps:,} steps", env, named, oracle, docs / f"benchmarks_{env}.png")
    no_regret = {
        key: named for key, named in groups.items() if key[0] == base_env_id(key[0]) and {"mvrl", "oracle"} <= set(named)
    }
    if no_regret:
        lines += ["### No regret: MVRL on the fully observed originals", "", "TD3 (`oracle`) and MVRL on the same budget.", ""]
        for (env, steps), named in sorted(no_regret.items()):
            lines += [f"#### {env}, {steps:,} steps", "", *task_table(named, summary(named["oracle"])["final"]), ""]
    if ablation_runs:
        intro = "MVRL with each view off in turn and with clustering on, beside the default and the oracle."
        lines += ["### Ablations", "", intro, ""]
        for (env, steps), named in sorted(by_task(ablation_runs).items()):
            suite_runs = groups.get((env, steps), {})
            references = {name: suite_runs[name] for name in ABLATION_REFERENCES if name in suite_runs}
            oracle = groups.get((base_env_id(env), steps), {}).get("oracle", [])
            image = docs / f"benchmarks_ablation_{env}.png"
            heading, title = f"#### {env}, {steps:,} steps", f"{env}: ablations"
            lines += task_section(heading, title, {**references, **named}, oracle, image)
    return "\n".join(lines)


def tuning_table(results: Path) -> str:
    """
    The tuning runs: final return per seed, their mean, and the mean of the last 5 evaluations, per variant.

    :param results: the results root
    :return: Markdown
    """
    lines = []
    for (env, steps), named in sorted(by_task(load_runs(results / "tuning")).items()):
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
            f"{env}, {steps:,} steps, ranked by the final return over {ranking}:",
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
    parser.add_argument("report", choices=["benchmarks", "tuning"])
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--docs", type=Path, default=DOCS)
    args = parser.parse_args()
    if args.report == "tuning":
        replace_between(args.docs / "design.md", "tuning", tuning_table(args.results))
    else:
        replace_between(args.docs / "benchmarks.md", "report", benchmarks_page(args.results, args.docs))


if __name__ == "__main__":
    main()
