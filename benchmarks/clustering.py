"""
Time MultiViewKMeans against scikit-learn's KMeans and MiniBatchKMeans on synthetic three-view data.

Example::

    python benchmarks/clustering.py --sizes 100000 1000000 --repeats 3

Each method is timed from the raw views to a label for every row (fit + labels). The scikit-learn baselines run on the
concatenation of the views, z-scored per feature (the scaling is included in their time). Writes a markdown table to
``benchmarks/results/clustering.md`` and prints it.
"""

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import sklearn
import torch as th
from results_io import machine_details
from sklearn.cluster import KMeans, MiniBatchKMeans
from sklearn.metrics import adjusted_rand_score
from threadpoolctl import threadpool_limits

from sb3_mvrl.common.clustering import MultiViewKMeans

# (n_features, centre spread, scale): two informative views in different units and a larger view of pure noise
VIEWS = ((32, 0.8, 1.0), (48, 0.6, 5.0), (64, 0.0, 10.0))


def make_views(n_samples: int, n_clusters: int, seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    """
    Planted clusters: in view ``v``, row ``i`` is ``scale_v * (spread_v * mu_{y_i}^v + eps_i)`` with standard normal
    ``mu`` and ``eps``, so a spread of 0 gives a view of pure noise.

    :param n_samples: Number of rows
    :param n_clusters: Number of planted clusters
    :param seed: Seed of the data generator
    :return: The views (float32) and the planted labels
    """
    rng = np.random.default_rng(seed)
    labels = rng.integers(n_clusters, size=n_samples)
    views = []
    for n_features, spread, scale in VIEWS:
        view = rng.standard_normal(size=(n_samples, n_features), dtype=np.float32)
        if spread > 0:
            view += (spread * rng.standard_normal(size=(n_clusters, n_features))).astype(np.float32)[labels]
        view *= scale
        views.append(view)
    return views, labels


def zscore_concat(views: list[np.ndarray]) -> np.ndarray:
    """
    :param views: The views
    :return: Their concatenation, each feature scaled to zero mean and unit variance
    """
    x = np.concatenate(views, axis=1)
    x -= x.mean(axis=0)
    x /= x.std(axis=0)
    return x


def run_mvkmeans(views: list[np.ndarray], model: MultiViewKMeans) -> np.ndarray:
    """
    :param views: The views
    :param model: The estimator
    :return: A label for every row
    """
    return model.fit_predict(views)


def run_sklearn(views: list[np.ndarray], model: KMeans | MiniBatchKMeans) -> np.ndarray:
    """
    :param views: The views
    :param model: The estimator, fitted on the z-scored concatenation of the views
    :return: A label for every row
    """
    return model.fit(zscore_concat(views)).labels_


def time_method(
    run: Callable[[list[np.ndarray]], np.ndarray], views: list[np.ndarray], truth: np.ndarray, repeats: int
) -> dict[str, float]:
    """
    :param run: Computes a label for every row from the views
    :param views: The views
    :param truth: Planted labels
    :param repeats: Number of timed runs
    :return: Median and minimum wall-clock seconds, median CPU seconds and ARI of the last run
    """
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        labels = run(views)
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return {
        "median": statistics.median(walls),
        "min": min(walls),
        "cpu": statistics.median(cpus),
        "ari": adjusted_rand_score(truth, labels),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000], help="Numbers of rows")
    parser.add_argument("--repeats", type=int, default=3, help="Timed runs per method and size")
    parser.add_argument("--n-clusters", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2, help="Torch, BLAS and OpenMP threads")
    parser.add_argument("--data-seed", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0, help="Seed of every clustering method")
    parser.add_argument("--kmeans-n-init", type=int, default=1, help="n_init of scikit-learn's KMeans")
    parser.add_argument("--kmeans-max-iter", type=int, default=300, help="max_iter of scikit-learn's KMeans")
    parser.add_argument(
        "--skip-kmeans-above", type=int, default=None, help="Skip scikit-learn's KMeans for more rows than this"
    )
    parser.add_argument("--output", type=Path, default=Path(__file__).parent / "results" / "clustering.md")
    args = parser.parse_args()

    th.set_num_threads(args.threads)
    mvkm = MultiViewKMeans(n_clusters=args.n_clusters, seed=args.seed)
    rows = []
    load_before = os.getloadavg()
    with threadpool_limits(limits=args.threads):
        # Untimed warm-up: thread pools and lazily loaded kernels
        warmup_views, _ = make_views(5_000, args.n_clusters, args.data_seed)
        run_mvkmeans(warmup_views, MultiViewKMeans(n_clusters=args.n_clusters, seed=args.seed))
        run_sklearn(warmup_views, KMeans(args.n_clusters, n_init=1, random_state=args.seed))
        run_sklearn(warmup_views, MiniBatchKMeans(args.n_clusters, random_state=args.seed))
        for n_samples in args.sizes:
            views, truth = make_views(n_samples, args.n_clusters, args.data_seed + n_samples)
            kmeans = KMeans(args.n_clusters, n_init=args.kmeans_n_init, max_iter=args.kmeans_max_iter, random_state=args.seed)
            minibatch = MiniBatchKMeans(args.n_clusters, random_state=args.seed)
            methods = {
                "MultiViewKMeans": partial(run_mvkmeans, model=mvkm),
                "sklearn KMeans": partial(run_sklearn, model=kmeans),
                "sklearn MiniBatchKMeans": partial(run_sklearn, model=minibatch),
            }
            if args.skip_kmeans_above is not None and n_samples > args.skip_kmeans_above:
                del methods["sklearn KMeans"]
            for name, run in methods.items():
                result = time_method(run, views, truth, args.repeats)
                rows.append((n_samples, name, result))
                print(
                    f"{n_samples:>9,} {name:<24} {result['median']:7.2f} s (min {result['min']:.2f}, "
                    f"cpu {result['cpu']:.2f})  ARI {result['ari']:.4f}",
                    flush=True,
                )
            del views, truth

    load_after = os.getloadavg()
    view_text = "; ".join(
        f"{n_features} dims, {f'centre spread {spread} + unit noise' if spread > 0 else 'unit noise only'}, x{scale:g}"
        for n_features, spread, scale in VIEWS
    )
    lines = [
        "# MultiViewKMeans vs scikit-learn",
        "",
        f"- Machine: {machine_details()}",
        f"- Threads: torch.set_num_threads({args.threads}), threadpoolctl limits BLAS/OpenMP to {args.threads}",
        f"- Versions: torch {th.__version__}, scikit-learn {sklearn.__version__}, numpy {np.__version__}",
        f"- Data: {args.n_clusters} planted clusters, three float32 views ({view_text}); data seed {args.data_seed} + n_rows",
        f"- Seeds: every method uses seed / random_state {args.seed}; {args.repeats} timed runs per cell",
        f"- MultiViewKMeans (defaults): n_init={mvkm.n_init}, max_iter={mvkm.max_iter}, tol={mvkm.tol}, "
        f"max_fit_samples={mvkm.max_fit_samples}, chunk_size={mvkm.chunk_size}, gamma={mvkm.gamma}, device={mvkm.device}",
        f"- sklearn KMeans: n_init={args.kmeans_n_init}, max_iter={args.kmeans_max_iter}, lloyd; MiniBatchKMeans: defaults"
        " (batch_size=1024); both on the z-scored concatenation (144 dims), scaling included in the time"
        + (f"; KMeans skipped above {args.skip_kmeans_above:,} rows" if args.skip_kmeans_above is not None else ""),
        "- Time: fit + a label for every row, wall-clock median (min) over runs, and process CPU time (all threads),"
        " after an untimed warm-up; the machine is shared with other jobs, so timings are noisy"
        f" (1-minute load average {load_before[0]:.1f} before, {load_after[0]:.1f} after, on {os.cpu_count()} CPUs)",
        "",
        "| rows | method | fit + label, s (median) | min, s | CPU, s | ARI vs planted |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for n_samples, name, result in rows:
        lines.append(
            f"| {n_samples:,} | {name} | {result['median']:.2f} | {result['min']:.2f} | {result['cpu']:.2f} |"
            f" {result['ari']:.4f} |"
        )
    table = "\n".join(lines) + "\n"
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(table)
    print()
    print(table)


if __name__ == "__main__":
    main()
