"""What every benchmark script records with its results: the machine, the commit, and one JSON line per result."""

import argparse
import json
import os
import platform
import subprocess
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any


def machine() -> str:
    """The machine a figure was measured on, as the results files record it."""
    return f"{platform.machine()} {platform.processor() or platform.platform()}"


def cpuinfo(path: str | Path = "/proc/cpuinfo") -> dict[str, str]:
    """
    :param path: the file that describes the processors (Linux's)
    :return: the first processor's fields (every core of one machine has the same); empty where it cannot be read
    """
    try:
        lines = Path(path).read_text().splitlines()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in lines:
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def machine_details() -> str:
    """The machine in full, for a page that quotes timings: platform, processor model and number of CPUs."""
    processor = cpuinfo().get("model name") or platform.processor()
    return f"{platform.platform()}, {processor or 'unknown processor'}, nproc={os.cpu_count()}"


# What a run's numbers depend on beyond the code and the seed: the same command can part after a few updates on a
# machine whose arithmetic differs, and may with other releases of these (docs/benchmarks.md, "Reproducing a run")
PACKAGES = ("torch", "stable_baselines3", "rl_zoo3", "gymnasium", "mujoco", "numpy")


def processor(path: str | Path = "/proc/cpuinfo") -> str:
    """
    The processor as far as float results go: its model name, vendor, family, model and stepping, whether it has
    AVX-512, and the instruction set that torch dispatches its CPU kernels to.

    :param path: the file that describes the processors (Linux's, see :func:`cpuinfo`); where it cannot be read,
        only what ``platform`` and torch say
    :return: e.g. ``AMD EPYC (AuthenticAMD/26/2/1), avx512f, torch AVX512``
    """
    import torch as th

    capability = f"torch {th.backends.cpu.get_cpu_capability()}"
    fields = cpuinfo(path)
    if not fields:
        return f"{platform.processor() or 'unknown'}, avx512f unknown, {capability}"
    identity = "/".join(fields.get(key, "?") for key in ("vendor_id", "cpu family", "model", "stepping"))
    avx512 = "avx512f" if "avx512f" in fields.get("flags", "").split() else "no avx512f"
    return f"{fields.get('model name', 'unknown')} ({identity}), {avx512}, {capability}"


def packages() -> dict[str, str]:
    """:return: the installed version of each of ``PACKAGES``, ``absent`` for one that is not installed"""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "absent"
    return versions


CHECKOUT = Path(__file__).resolve().parent.parent


def commit(root: Path = CHECKOUT) -> str:
    """
    :param root: a checkout (default: this one)
    :return: the commit it holds, with ``-dirty`` when its code (the package, ``hyperparams/``, ``train.py``, the
        benchmark scripts) differs from it, or ``unknown`` outside git or without it (a cluster node)
    """
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root)
    except FileNotFoundError:
        return "unknown"
    if head.returncode != 0:
        return "unknown"
    code = ["sb3_mvrl", "hyperparams", "train.py", "benchmarks/*.py"]
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", *code], cwd=root).returncode
    return head.stdout.strip() + ("-dirty" if dirty else "")


def append_result(path: Path, result: dict[str, Any]) -> None:
    """
    Append ``result`` to a JSON-lines results file, creating its folder if needed.

    :param path: the results file
    :param result: one result (JSON-serialisable)
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as file:
        file.write(json.dumps(result) + "\n")


def add_model_arguments(parser: argparse.ArgumentParser, algos: list[str], results: Path) -> None:
    """
    The options of a script that looks into one saved model: ``--model``, ``--env``, ``--algo``, ``--threads``,
    ``--record`` and ``--run``.

    :param parser: the script's parser
    :param algos: the algorithms it loads
    :param results: the JSON-lines file that ``--record`` appends to
    """
    parser.add_argument("--model", type=Path, required=True, help="a saved model (.zip)")
    parser.add_argument("--env", required=True, help="the task it was trained on")
    parser.add_argument("--algo", choices=sorted(algos), default="mvrl")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--record", action="store_true", help=f"append the result to {results.name}")
    parser.add_argument(
        "--run",
        default=None,
        help="the benchmark run the model is the final model of, as its results folder (long/mvrl/HalfCheetahNoVel-v5_1): "
        "report.py long then shows the record with the run",
    )


def load_model(parser: argparse.ArgumentParser, args: argparse.Namespace, algos: dict[str, Any]) -> Any:
    """
    Load the model of :func:`add_model_arguments`' options on the CPU, with ``--threads`` torch threads. A model
    trained with VecNormalize is refused: the scripts feed it raw observations.

    :param parser: the script's parser (its error exits)
    :param args: the parsed options
    :param algos: the algorithm class of each ``--algo`` name
    :return: the model
    """
    # Beside a checkpoint's model, or in the RL Zoo's run folder (<run>/<env>.zip and <run>/<env>/vecnormalize.pkl)
    if any((folder / "vecnormalize.pkl").is_file() for folder in (args.model.parent, args.model.parent / args.env)):
        parser.error(f"{args.model} was trained with VecNormalize; this script feeds it raw observations")
    import torch as th

    th.set_num_threads(args.threads)
    return algos[args.algo].load(args.model, device="cpu")


def model_record(args: argparse.Namespace, num_timesteps: int, **fields: Any) -> dict[str, Any]:
    """
    :param args: the parsed options of :func:`add_model_arguments`
    :param num_timesteps: the model's steps of training
    :param fields: the script's own fields
    :return: the record of a result on one model: which model, the fields, and what the numbers depend on
    """
    return {
        "model": str(args.model),
        "run": args.run,
        "num_timesteps": int(num_timesteps),
        "env": args.env,
        "algo": args.algo,
        **fields,
        "threads": args.threads,
        "commit": commit(),
        "machine": machine(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
