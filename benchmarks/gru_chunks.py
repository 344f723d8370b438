"""
Cost of the history GRU against how many window steps each GRU step reads (``history_chunk_size``).

The window is HalfCheetah-v5's: 15 (observation, action, mask) triples of 17 + 6 + 1 numbers, batch 256,
GRU 32, as in MVRL's default update. The figure is the median over ``--repeats`` blocks of the mean time of
one forward pass (no gradient, as for the target encoder) and of one forward + backward pass (as for the
online encoder).

    python benchmarks/gru_chunks.py --threads 1
"""

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch as th
from results_io import append_result, machine
from torch import nn


def milliseconds(function: Callable[[], object], calls: int, repeats: int) -> float:
    for _ in range(10):
        function()
    blocks = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        blocks.append((time.perf_counter() - start) * 1000 / calls)
    return round(float(np.median(blocks)), 3)


def gru_costs(gru: nn.GRU, inputs: th.Tensor, calls: int, repeats: int) -> tuple[float, float]:
    """Milliseconds of one forward pass without gradient, and of one forward + backward pass."""

    def forward() -> None:
        with th.no_grad():
            gru(inputs)

    def forward_backward() -> None:
        gru(inputs)[1].sum().backward()

    return milliseconds(forward, calls, repeats), milliseconds(forward_backward, calls, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--chunks", type=int, nargs="+", default=[1, 2, 3, 5, 15])
    parser.add_argument("--history-length", type=int, default=15)
    parser.add_argument("--step-dim", type=int, default=17 + 6 + 1)
    parser.add_argument("--hidden-size", type=int, default=32)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--calls", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None, help="append the result as a JSON line")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    th.manual_seed(0)
    rows = []
    for chunk in args.chunks:
        gru_steps = -(-args.history_length // chunk)
        gru = nn.GRU(chunk * args.step_dim, args.hidden_size, batch_first=True)
        inputs = th.randn(args.batch_size, gru_steps, chunk * args.step_dim)

        forward_ms, forward_backward_ms = gru_costs(gru, inputs, args.calls, args.repeats)
        rows.append(
            {"chunk": chunk, "gru_steps": gru_steps, "forward_ms": forward_ms, "forward_backward_ms": forward_backward_ms}
        )
        print(json.dumps(rows[-1]), flush=True)
    result = {
        "history_length": args.history_length,
        "step_dim": args.step_dim,
        "hidden_size": args.hidden_size,
        "batch_size": args.batch_size,
        "threads": args.threads,
        "machine": machine(),
        "rows": rows,
    }
    if args.out is not None:
        append_result(args.out, result)


if __name__ == "__main__":
    main()
