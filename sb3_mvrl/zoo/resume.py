"""
``train.py --checkpoint-freq N --checkpoint-dir DIR``: an RL Zoo run that writes resumable checkpoints and, run again
with the same command, goes on from the newest complete one (:mod:`sb3_mvrl.common.checkpoints`).

The RL Zoo's own continue-training path loads the model and its replay buffer (``-i``); this adds the VecNormalize
statistics, the evaluations so far, the callbacks' counters and the random states, and trains to the run's
``n_timesteps`` in all with ``learn(reset_num_timesteps=False)`` instead of ``n_timesteps`` more.

Each checkpoint records the run's settings (algorithm, env, seed, hyperparameters, evaluation schedule; not
``n_timesteps``, so that a finished run can be trained on for longer), and a resume with other settings stops at once
with the differences. SIGUSR1 writes a checkpoint at the next step and training goes on; SIGTERM (what a scheduler
sends before it preempts a job) writes one and exits with status 143 (128 + 15), so that the same command resumes it.
"""

import argparse
import signal
import sys
from pathlib import Path
from typing import Any

from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_mvrl.common.checkpoints import Checkpoint, ResumableCheckpointCallback, normalise_settings, set_aside_monitor_files

# Signals that write a checkpoint and let training go on, and those that stop it after one (SIGUSR1 is POSIX only)
SAVE_SIGNALS = tuple(getattr(signal, name) for name in ("SIGUSR1",) if hasattr(signal, name))
STOP_SIGNALS = (signal.SIGTERM,)
# In a run folder: the checkpoint folder of the run that writes into it
RUN_MARK = ".checkpoint_dir"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """
    The checkpoint options of ``train.py``.

    :param parser: the parser to add them to
    """
    parser.add_argument(
        "--checkpoint-freq",
        type=int,
        default=0,
        help="steps between two resumable checkpoints (model, replay buffer, VecNormalize, evaluations, random states); "
        "0: none. Running the same command again resumes from the newest complete one",
    )
    parser.add_argument(
        "--checkpoint-dir",
        type=Path,
        default=None,
        help="the run's checkpoint folder (required with --checkpoint-freq; on a cluster, a shared path)",
    )


def seed_arguments(argv: list[str], checkpoint: Checkpoint | None) -> list[str]:
    """
    :param argv: the command line of ``train.py``, without the checkpoint options
    :param checkpoint: the checkpoint the run resumes from (None: a fresh run)
    :return: ``argv``, with ``--seed`` of the checkpoint when it gives none or a negative one (the RL Zoo would draw a
        random one, and the resume would be refused for it)
    """
    settings = None if checkpoint is None else checkpoint.settings()
    if settings is None or "seed" not in settings:
        return argv
    kept, given = [], None
    arguments = iter(argv)
    for argument in arguments:
        name, equals, value = argument.partition("=")
        # argparse takes any unambiguous prefix: of the RL Zoo's options, "--se" and longer name only --seed
        if len(name) >= 4 and "--seed".startswith(name):
            given = value if equals else next(arguments, "")
            continue
        kept.append(argument)
    if given is not None:
        try:
            # A negative seed asks the RL Zoo for a random one, which the resume would refuse: the checkpoint's instead
            if int(given) >= 0:
                return argv
        except ValueError:
            # No seed (a missing value, another option): argparse's error to give
            return argv
    return [*kept, "--seed", str(settings["seed"])]


class ResumableExperimentManager(ExperimentManager):
    """
    The RL Zoo's experiment manager with resumable checkpoints.

    :param args: as ``ExperimentManager``
    :param checkpoint_freq: steps between two checkpoints
    :param checkpoint_dir: the run's checkpoint folder
    :param checkpoint: its newest complete checkpoint, as the caller found it (each look reads the replay buffer
        through to check its hash), or None for a fresh run
    :param kwargs: as ``ExperimentManager``
    """

    def __init__(self, *args: Any, checkpoint_freq: int, checkpoint_dir: Path, checkpoint: Checkpoint | None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        if self.optimize_hyperparameters:
            raise ValueError("--checkpoint-freq resumes a training run; it does not apply to -optimize: leave it out.")
        if self.trained_agent:
            raise ValueError("--checkpoint-freq resumes from its own checkpoints: leave out --trained-agent (-i).")
        self.checkpoint_freq = checkpoint_freq
        self.checkpoint_dir = Path(checkpoint_dir)
        self.checkpoint = checkpoint
        self.checkpoint_callback: ResumableCheckpointCallback | None = None
        self.settings: dict[str, Any] | None = None
        if self.checkpoint is not None:
            # The RL Zoo's continue-training path loads this model, and the replay buffer beside it
            self.trained_agent = str(self.checkpoint.model_path)
            self.continue_training = True
            print(f"Resuming from {self.checkpoint.path} (step {self.checkpoint.step})")

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        hyperparams, saved_hyperparams = super().read_hyperparameters()
        # What makes the run: n_timesteps is left out, so that a finished run can be trained on for longer. Taken as
        # plain values now: the RL Zoo later writes into some of these objects (gamma into a normalize dict)
        settings: dict[str, Any] = {
            "algo": self.algo,
            "env": self.env_name.gym_id,
            "seed": self.seed,
            "hyperparams": {name: value for name, value in saved_hyperparams.items() if name != "n_timesteps"},
            "env_kwargs": self.env_kwargs,
            "eval_freq": self.eval_freq,
            "n_eval_episodes": self.n_eval_episodes,
            "n_eval_envs": self.n_eval_envs,
        }
        if self.eval_env_kwargs and self.eval_env_kwargs != self.env_kwargs:
            settings["eval_env_kwargs"] = self.eval_env_kwargs
        self.settings = normalise_settings(settings)
        if self.checkpoint is not None:
            # Before any env or model is built, and before anything in the run folder changes
            self.checkpoint.check_settings(self.settings)
            self._go_on_in_the_run_folder(self.checkpoint)
        return hyperparams, saved_hyperparams

    def _go_on_in_the_run_folder(self, checkpoint: Checkpoint) -> None:
        """
        With the same log folder (-f), the run goes on in its own run folder rather than in the next one that the RL
        Zoo numbers (another -f, or a folder that is gone, gets a new one there). The folder must carry this run's
        mark: a run folder of that name may have been removed and its number taken by another run since.

        :param checkpoint: the checkpoint the run resumes from
        """
        run_folder = checkpoint.run_folder()
        if run_folder is None or run_folder.parent != Path(self.log_path).resolve():
            return
        mark = run_folder / RUN_MARK
        if not mark.is_file() or mark.read_text() != str(self.checkpoint_dir.resolve()):
            return
        # Read by create_log_folder, create_envs (the monitor files), create_callbacks and the final save, all later
        self.save_path = str(run_folder)
        self.params_path = f"{self.save_path}/{self.env_name}"
        set_aside_monitor_files(run_folder, checkpoint.step, checkpoint.written_at())

    def create_log_folder(self) -> None:
        super().create_log_folder()
        # Marks the run folder as this run's, whose checkpoints are in checkpoint_dir (see _go_on_in_the_run_folder)
        (Path(self.save_path) / RUN_MARK).write_text(str(self.checkpoint_dir.resolve()))

    def create_callbacks(self) -> None:
        super().create_callbacks()
        evaluations = [callback for callback in self.callbacks if isinstance(callback, EvalCallback)]
        self.checkpoint_callback = ResumableCheckpointCallback(
            max(self.checkpoint_freq // self.n_envs, 1),
            self.checkpoint_dir,
            eval_callback=evaluations[0] if evaluations else None,
            settings=self.settings,
            save_signals=SAVE_SIGNALS,
            stop_signals=STOP_SIGNALS,
            verbose=self.verbose,
            run_folder=Path(self.save_path).resolve(),
        )
        # Last, so that an evaluation at a checkpoint's step is in that checkpoint
        self.callbacks.append(self.checkpoint_callback)

    def _maybe_normalize(self, env: VecEnv, eval_env: bool) -> VecEnv:
        if self.checkpoint is None or not self.checkpoint.vec_normalize_path.is_file():
            return super()._maybe_normalize(env, eval_env)
        env = VecNormalize.load(str(self.checkpoint.vec_normalize_path), env)
        if eval_env:
            # As the RL Zoo does for a loaded agent: the evaluation env reads the training env's statistics
            env.training = False
            env.norm_reward = False
        return env

    def setup_experiment(self) -> tuple[BaseAlgorithm, dict[str, Any]] | None:
        result = super().setup_experiment()
        if result is not None and self.checkpoint is not None:
            assert self.checkpoint_callback is not None
            # The RL Zoo has loaded the model and its replay buffer: the random states last, since loading reseeds
            self.checkpoint.load_rest(result[0], replay_buffer=False)
            self.checkpoint_callback.restore(self.checkpoint)
            # The RL Zoo's other callbacks count calls too (its CheckpointCallback saves every --save-freq calls and
            # names the file by step): they go on from the checkpoint's count, as if training had not stopped
            for callback in self.callbacks:
                callback.n_calls = self.checkpoint_callback.n_calls
        return result

    def learn(self, model: BaseAlgorithm) -> None:
        self._learn(model)
        callback = self.checkpoint_callback
        if callback is not None and callback.stopped_by is not None:
            # Not a finished run: exit before the RL Zoo saves the model as if it were
            print(
                f"{callback.stopped_by.name}: stopped at step {model.num_timesteps} after a checkpoint in "
                f"{self.checkpoint_dir}; run the same command again to resume.",
                file=sys.stderr,
                flush=True,
            )
            raise SystemExit(128 + int(callback.stopped_by))

    def _learn(self, model: BaseAlgorithm) -> None:
        try:
            self._learn_from_checkpoint(model)
        except (EOFError, ConnectionError):
            # --vec-env subproc: a SIGTERM to the process group (a scheduler's, timeout's) ends the env workers too,
            # and the next env step fails before a step can write the stop's checkpoint: it is written now
            if self.checkpoint_callback is None or not self.checkpoint_callback.stopped_when_training_failed():
                raise
        finally:
            # SB3 tells callbacks nothing of a learn() that raised (the RL Zoo catches KeyboardInterrupt and saves)
            if self.checkpoint_callback is not None:
                self.checkpoint_callback.restore_signal_handlers()

    def _learn_from_checkpoint(self, model: BaseAlgorithm) -> None:
        if self.checkpoint is None:
            super().learn(model)
            return
        learn = model.learn

        def resumed_learn(total_timesteps: int, **kwargs: Any) -> BaseAlgorithm:
            # Back to the class's method before anything saves the model (a checkpoint pickles its attributes)
            del model.learn
            return learn(total_timesteps - model.num_timesteps, reset_num_timesteps=False, **kwargs)

        model.learn = resumed_learn  # type: ignore[method-assign]
        super().learn(model)
