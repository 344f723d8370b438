"""Entry points: the RL Zoo's scripts, run with MVRL and the partially observed tasks registered."""

import argparse
import functools
import importlib
import re
import runpy
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_mvrl.common.checkpoints import hold_checkpoint_folder, latest_checkpoint
from sb3_mvrl.zoo import resume
from sb3_mvrl.zoo.registration import loading_for_inference, register

PLOTS = ("all_plots", "plot_from_file", "plot_train")
PROG = "python -m sb3_mvrl.zoo"
USAGE = f"""usage: {PROG} COMMAND [OPTIONS]

Runs an RL Zoo script with the algorithms mvrl, mvsac and td3_history added, the sb3_mvrl task ids registered and
sb3_mvrl's hyperparameter files as the default. Each command takes the options of the RL Zoo script
(COMMAND -h lists them).

commands:
  train                  rl_zoo3.train (also -optimize)
  enjoy                  rl_zoo3.enjoy
  record_video           rl_zoo3.record_video
  plot all_plots         rl_zoo3.plots.all_plots (also: {PROG} all_plots)
  plot plot_from_file    rl_zoo3.plots.plot_from_file (also: {PROG} plot_from_file)
  plot plot_train        rl_zoo3.plots.plot_train (also: {PROG} plot_train)

The plot commands also take --save-figures DIR: every figure the script would show is written to DIR.
"""


def train() -> None:
    """
    Run ``rl_zoo3.train`` on the command line arguments; with ``--checkpoint-freq N --checkpoint-dir DIR`` the run
    writes resumable checkpoints, and the same command run again resumes it (:mod:`sb3_mvrl.zoo.resume`).
    """
    register()
    zoo_train = importlib.import_module("rl_zoo3.train")

    parser = argparse.ArgumentParser(add_help=False, usage=argparse.SUPPRESS)
    resume.add_arguments(parser)
    if {"-h", "--help"} & set(sys.argv[1:]):
        # The RL Zoo's parser prints its own options and exits: ours first, since it never sees them (and no
        # checkpoint is looked up, which reads the replay buffer through)
        print(parser.format_help().replace("options:", "sb3_mvrl's resumable checkpoints:", 1))
        zoo_train.train()
        return
    ours, sys.argv[1:] = parser.parse_known_args(sys.argv[1:])
    if ours.checkpoint_freq < 0:
        raise SystemExit(f"--checkpoint-freq must be at least 0, got {ours.checkpoint_freq}.")
    if ours.checkpoint_freq == 0:
        if ours.checkpoint_dir is not None:
            raise SystemExit("--checkpoint-dir needs --checkpoint-freq: without it the run writes no checkpoint there.")
        zoo_train.train()
        return
    if ours.checkpoint_dir is None:
        raise SystemExit("--checkpoint-freq needs --checkpoint-dir: the folder where the run's checkpoints go.")
    # Before the look-up, and for the whole run: another train.py that writes this folder (or goes on in the run folder
    # it records) refuses to start rather than pruning this one's checkpoints
    hold_checkpoint_folder(ours.checkpoint_dir)
    # Looked up once: each look reads the replay buffer through to check its hash
    checkpoint = latest_checkpoint(ours.checkpoint_dir)
    sys.argv[1:] = resume.seed_arguments(sys.argv[1:], checkpoint)
    manager = functools.partial(
        resume.ResumableExperimentManager,
        checkpoint_freq=ours.checkpoint_freq,
        checkpoint_dir=ours.checkpoint_dir,
        checkpoint=checkpoint,
    )
    original = zoo_train.ExperimentManager
    zoo_train.ExperimentManager = manager  # type: ignore[misc]
    try:
        zoo_train.train()
    finally:
        zoo_train.ExperimentManager = original  # type: ignore[misc]


def enjoy() -> None:
    """Run ``rl_zoo3.enjoy`` on the command line arguments."""
    register()
    try:
        from rl_zoo3.enjoy import enjoy as zoo_enjoy
    except ModuleNotFoundError as error:
        # rl_zoo3.enjoy imports requests, which rl-zoo3 does not declare as a dependency
        raise SystemExit(f"rl_zoo3.enjoy needs {error.name}: pip install {error.name}") from error

    with loading_for_inference():
        zoo_enjoy()


def record_video() -> None:
    """Run ``rl_zoo3.record_video`` (a script without a function to call) on the command line arguments."""
    register()
    with loading_for_inference():
        runpy.run_module("rl_zoo3.record_video", run_name="__main__")


def _save_figures_on_show(folder: Path) -> None:
    # The RL Zoo's plot scripts end in plt.show() (plot_train and the rliable figures have no output option):
    # on a machine without a display, write the open figures to files instead
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    saved = 0

    def show(*args: Any, **kwargs: Any) -> None:
        nonlocal saved
        folder.mkdir(parents=True, exist_ok=True)
        for number in plt.get_fignums():
            figure = plt.figure(number)
            manager = figure.canvas.manager
            title = figure.get_label() or (manager.get_window_title() if manager is not None else "") or "figure"
            saved += 1
            path = folder / f"{saved:02d}_{re.sub(r'[^A-Za-z0-9.-]+', '_', title).strip('_')}.png"
            figure.savefig(path)
            print(f"Saved {path}")
        plt.close("all")

    plt.show = show


def plot(name: str) -> None:
    """
    Run one of the RL Zoo's plot scripts on the command line arguments.

    Besides the script's own options, ``--save-figures DIR`` writes every figure it would show to ``DIR``.

    :param name: ``all_plots``, ``plot_from_file`` or ``plot_train``
    """
    if name not in PLOTS:
        raise SystemExit(f"{PROG} plot: unknown plot {name!r}, choose one of {', '.join(PLOTS)}")
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--save-figures", type=Path, default=None)
    ours, sys.argv[1:] = parser.parse_known_args(sys.argv[1:])
    register()
    try:
        from rl_zoo3 import plots
    except ImportError as error:
        raise SystemExit(f"The plots need the RL Zoo's plot dependencies ({error}): pip install 'rl_zoo3[plots]'") from error
    if ours.save_figures is not None:
        _save_figures_on_show(ours.save_figures)
    getattr(plots, name)()


def main(argv: list[str] | None = None) -> None:
    """
    ``python -m sb3_mvrl.zoo COMMAND [OPTIONS]``: see ``USAGE``.

    :param argv: the command and its options (default: ``sys.argv[1:]``)
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        raise SystemExit(0 if argv else 2)
    command, options = argv[0], argv[1:]
    commands: dict[str, Callable[[], None]] = {"train": train, "enjoy": enjoy, "record_video": record_video}
    commands.update({name: functools.partial(plot, name) for name in PLOTS})
    if command == "plot":
        if not options or options[0] in ("-h", "--help"):
            print(USAGE)
            raise SystemExit(0 if options else 2)
        command, options = options[0], options[1:]
        run: Callable[[], None] = functools.partial(plot, command)
    elif command in commands:
        run = commands[command]
    else:
        print(USAGE, file=sys.stderr)
        raise SystemExit(f"{PROG}: unknown command {command!r}")
    # The RL Zoo's scripts read sys.argv; the program name shows in their --help and error messages
    sys.argv = [f"{PROG} {command}", *options]
    run()
