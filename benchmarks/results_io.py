"""What every benchmark script records with its results: the machine, and one JSON line per result."""

import json
import platform
from pathlib import Path
from typing import Any


def machine() -> str:
    """The machine a figure was measured on, as the results files record it."""
    return f"{platform.machine()} {platform.processor() or platform.platform()}"


def append_result(path: Path, result: dict[str, Any]) -> None:
    """
    Append ``result`` to a JSON-lines results file, creating its folder if needed.

    :param path: the results file
    :param result: one result (JSON-serialisable)
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as file:
        file.write(json.dumps(result) + "\n")
