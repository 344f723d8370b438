"""What every benchmark script records with its results: the machine, the commit, and one JSON line per result."""

import json
import os
import platform
import subprocess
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
