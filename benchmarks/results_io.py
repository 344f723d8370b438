"""What every benchmark script records with its results: the machine, the commit, and one JSON line per result."""

import json
import os
import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any


def machine() -> str:
    """The machine a figure was measured on, as the results files record it."""
    return f"{platform.machine()} {platform.processor() or platform.platform()}"


def machine_details() -> str:
    """The machine in full, for a page that quotes timings: platform, processor model and number of CPUs."""
    processor = platform.processor()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            names = [line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")]
        processor = names[0] if names else processor
    except OSError:
        pass
    return f"{platform.platform()}, {processor or 'unknown processor'}, nproc={os.cpu_count()}"


# What a run's numbers depend on beyond the code: the same commit and seed part after a few thousand updates on another
# processor or another release of these (docs/benchmarks.md, "Reproducing a run")
PACKAGES = ("torch", "stable_baselines3", "rl_zoo3", "gymnasium", "mujoco", "numpy")


def processor() -> str:
    """The processor's model name and whether it has AVX-512, on which float results of the same code can differ."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            lines = cpuinfo.readlines()
    except OSError:
        return platform.processor() or "unknown"
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
    return f"{names[0] if names else 'unknown'}, {'avx512f' if 'avx512f' in flags else 'no avx512f'}"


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
        benchmark scripts) differs from it, or ``unknown`` outside git
    """
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root)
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
