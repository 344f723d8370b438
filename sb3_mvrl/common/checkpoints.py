"""
Checkpoints that a run resumes from after a stop (a preempted machine, a crash, a SIGKILL).

SB3's ``CheckpointCallback`` writes the model, the replay buffer and the VecNormalize statistics; this adds what a
resume needs besides (the evaluations so far, the callbacks' counters, the random states, the steps at which the run
resumed) and writes each checkpoint atomically: into a staging folder, then renamed, with a manifest of sizes and
hashes that a reader checks, so that a process killed at any moment leaves the last complete checkpoint::

    checkpoints = ResumableCheckpointCallback(50_000, "run/checkpoint", eval_callback=eval_callback)
    checkpoint = latest_checkpoint("run/checkpoint")
    if checkpoint is None:
        model = MVRL("MlpMultiViewPolicy", env, seed=1)
    else:
        model = checkpoint.load(MVRL, env)
        checkpoints.restore(checkpoint)
    model.learn(1_000_000 - model.num_timesteps, callback=[eval_callback, checkpoints], reset_num_timesteps=False)

A checkpoint records the run's settings when the callback is given them, and a resume with other settings is refused
(:class:`CheckpointMismatchError`). With ``save_signals``, a signal (SIGUSR1, say) writes a checkpoint at the next
step and training goes on; with ``stop_signals`` (SIGTERM, as a scheduler sends before it preempts a job), training
stops there after a checkpoint, so that a stop loses no work.
"""

import contextlib
import csv
import hashlib
import io
import json
import os
import pickle
import random
import shutil
import signal
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

try:
    import fcntl
except ImportError:  # Windows: no advisory locks, so none is taken
    fcntl = None  # type: ignore[assignment]

PREFIX = "step_"
STAGING = ".partial-"
MANIFEST = "manifest.json"
MODEL = "model.zip"
REPLAY_BUFFER = "replay_buffer.pkl"
VEC_NORMALIZE = "vecnormalize.pkl"
STATE = "state.pkl"
HISTORY_INPUT_SCALE = "history_input_scale.jsonl"
WRITER_LOCK = ".writer.lock"
# What the history input-scale records read: the newest transitions of the replay buffer
HISTORY_INPUT_TRANSITIONS = 10_000
_EVALUATIONS = ("evaluations_timesteps", "evaluations_results", "evaluations_length", "evaluations_successes")
_EVAL_SCALARS = ("best_mean_reward", "last_mean_reward")


class CheckpointFolderInUseError(RuntimeError):
    """Another process writes checkpoints into the folder."""


# The checkpoint folders whose writer lock this process holds, with the open file that holds it
_writer_locks: dict[Path, IO[str]] = {}


def hold_checkpoint_folder(folder: str | Path) -> None:
    """
    Take the checkpoint folder's writer lock, until :func:`release_checkpoint_folder` or the end of this process (a
    folder it already holds: nothing to do). One process at a time writes a folder, so that two runs of it (a
    scheduler's requeue beside a process that still runs) never delete or prune each other's checkpoints. The lock is
    an advisory ``flock`` on ``<folder>/.writer.lock``, let go when the process ends, however it ends; on a shared
    filesystem it holds across machines where the filesystem has locks (NFSv4 has). Where there are no such locks
    (Windows), none is taken.

    :param folder: the checkpoint folder (created if needed)
    :raises CheckpointFolderInUseError: when another process holds it
    """
    path = Path(folder).resolve()
    if path in _writer_locks or fcntl is None:
        return
    path.mkdir(parents=True, exist_ok=True)
    file = open(path / WRITER_LOCK, "a")  # noqa: SIM115  (kept open: the open file holds the lock)
    try:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        file.close()
        raise CheckpointFolderInUseError(
            f"Another process writes checkpoints into {path} (it holds {path / WRITER_LOCK}): stop it before this run "
            "resumes, or give this run a checkpoint folder of its own."
        ) from None
    _writer_locks[path] = file


def release_checkpoint_folder(folder: str | Path) -> None:
    """
    Let go of a checkpoint folder's writer lock before this process ends (one it does not hold: nothing to do).

    :param folder: the checkpoint folder
    """
    file = _writer_locks.pop(Path(folder).resolve(), None)
    if file is not None:
        with contextlib.suppress(OSError):
            file.close()


class CheckpointMismatchError(ValueError):
    """A checkpoint was written by a run with other settings than the run that would resume from it."""


def _plain(value: Any) -> Any:
    # What JSON has no value for, as the same text in every process: sets sorted, classes and functions by name,
    # arrays as lists, and an object whose repr shows its address (which differs from run to run) by its type
    if isinstance(value, (set, frozenset)):
        return sorted((_plain(item) if not isinstance(item, str) else item for item in value), key=repr)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, type) or callable(value):
        return f"{getattr(value, '__module__', '?')}.{getattr(value, '__qualname__', type(value).__qualname__)}"
    text = repr(value)
    if " at 0x" in text:
        return f"{type(value).__module__}.{type(value).__qualname__}"
    return text


def normalise_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """
    :param settings: a run's settings (nested dicts of names to values)
    :return: the same as plain JSON values, as a checkpoint stores them and compares them: keys as text, sorted;
        tuples as lists; sets sorted; arrays as lists; classes and functions by their qualified name; anything else
        that is not a JSON value by its ``repr`` (by its type when that shows a memory address)
    """

    def keys_as_text(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(name): keys_as_text(item) for name, item in value.items()}
        if isinstance(value, (list, tuple)):
            return [keys_as_text(item) for item in value]
        return value

    return json.loads(json.dumps(keys_as_text(settings), sort_keys=True, default=_plain))


def _flatten(settings: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for name, value in settings.items():
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{prefix}{name}."))
        else:
            flat[f"{prefix}{name}"] = value
    return flat


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync(path: Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def random_states(model: BaseAlgorithm) -> dict[str, Any]:
    """
    :param model: the model whose action space's generator is read too (random exploration samples it)
    :return: the generators a run draws from: Python's, NumPy's global one (SB3's action noise), torch's, the action
        space's
    """
    states: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": th.get_rng_state(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }
    if th.cuda.is_available():
        states["cuda"] = th.cuda.get_rng_state_all()
    return states


def set_random_states(model: BaseAlgorithm, states: dict[str, Any]) -> None:
    """
    Put back what :func:`random_states` read.

    :param model: the model
    :param states: the states
    """
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    th.set_rng_state(states["torch"])
    model.action_space.np_random.bit_generator.state = states["action_space"]
    if "cuda" in states and th.cuda.is_available():
        th.cuda.set_rng_state_all(states["cuda"])


@dataclass(frozen=True)
class Checkpoint:
    """
    One complete checkpoint: a folder ``step_<N>`` whose files match its manifest.

    :param path: the folder
    :param step: the step it was written at (``model.num_timesteps``)
    """

    path: Path
    step: int

    @property
    def model_path(self) -> Path:
        """The saved model."""
        return self.path / MODEL

    @property
    def replay_buffer_path(self) -> Path:
        """The saved replay buffer (absent for an algorithm without one)."""
        return self.path / REPLAY_BUFFER

    @property
    def vec_normalize_path(self) -> Path:
        """The VecNormalize statistics (absent when the env was not normalised)."""
        return self.path / VEC_NORMALIZE

    def state(self) -> dict[str, Any]:
        """
        :return: what SB3's files leave out: ``step``, ``n_envs``, ``resumed_at``, ``seconds`` (the wall time of
            training up to here, across the run's segments), ``evaluations`` (the evaluation callback's lists and best
            reward) and ``random`` (:func:`random_states`)
        """
        with open(self.path / STATE, "rb") as file:
            return pickle.load(file)

    def history_input_scale(self) -> list[dict[str, Any]]:
        """
        :return: the history input-scale records of the run up to this checkpoint (empty for a model without a history
            GRU), one per checkpoint
        """
        path = self.path / HISTORY_INPUT_SCALE
        if not path.is_file():
            return []
        return [json.loads(line) for line in path.read_text().splitlines() if line]

    def settings(self) -> dict[str, Any] | None:
        """
        :return: the settings of the run that wrote this checkpoint (:func:`normalise_settings`), or None when it
            recorded none
        """
        return self.state().get("settings")

    def check_settings(self, settings: dict[str, Any] | None) -> None:
        """
        Refuse to resume a run with other settings than those this checkpoint was written with: the run would go on
        as a mix of two.

        :param settings: the settings of the run that would resume (None: not checked)
        :raises CheckpointMismatchError: when a setting differs, naming each one
        """
        saved = self.settings()
        if settings is None or saved is None:
            return
        before, now = _flatten(saved), _flatten(normalise_settings(settings))

        def shown(flat: dict[str, Any], name: str) -> str:
            return repr(flat[name]) if name in flat else "unset"

        differences = [
            f"{name}: {shown(before, name)} in the checkpoint, {shown(now, name)} now"
            for name in sorted(before.keys() | now.keys())
            if shown(before, name) != shown(now, name)
        ]
        if differences:
            raise CheckpointMismatchError(
                f"The checkpoint {self.path} was written by a run with other settings ({'; '.join(differences)}). "
                "Resume it with the settings it was written with, or start afresh with another checkpoint folder "
                f"(or after deleting {self.path.parent})."
            )

    def run_folder(self) -> Path | None:
        """
        :return: the folder of the logs of the run that wrote this checkpoint, or None when it recorded none
            (written without one, or before run folders were recorded)
        """
        folder = self.state().get("run_folder")
        return None if folder is None else Path(folder)

    def written_at(self) -> float | None:
        """
        :return: when this checkpoint was written (seconds since the epoch), or None for one written before the time
            was recorded
        """
        return self.state().get("time")

    def resumed_at(self) -> list[int]:
        """
        :return: the steps at which the run that wrote this checkpoint had resumed (empty: it never stopped)
        """
        return list(self.state()["resumed_at"])

    def wrap_env(self, env: VecEnv) -> VecEnv:
        """
        :param env: the training env, as built for a fresh run but without ``VecNormalize``
        :return: the env with the saved VecNormalize statistics, when the checkpoint has them
        """
        if self.vec_normalize_path.is_file():
            return VecNormalize.load(str(self.vec_normalize_path), env)
        return env

    def load(self, algo_class: type[BaseAlgorithm], env: VecEnv, **kwargs: Any) -> BaseAlgorithm:
        """
        Load the model, its replay buffer and its VecNormalize statistics, then the random states, so that
        ``learn(..., reset_num_timesteps=False)`` goes on from here.

        :param algo_class: the algorithm (``MVRL``, ``TD3``, ...)
        :param env: the training env without ``VecNormalize`` (the saved statistics wrap it)
        :param kwargs: passed to ``algo_class.load``
        :return: the model, at ``num_timesteps == self.step``
        """
        model = algo_class.load(self.model_path, env=self.wrap_env(env), **kwargs)
        self.load_rest(model)
        return model

    def load_rest(self, model: BaseAlgorithm, replay_buffer: bool = True) -> None:
        """
        What :meth:`load` does after loading the model: the replay buffer (the episodes it was saved in the middle of
        end there) and the random states (last, since loading reseeds).

        :param model: the loaded model
        :param replay_buffer: load the replay buffer too (False: the caller has loaded it)
        """
        if replay_buffer and self.replay_buffer_path.is_file():
            model.load_replay_buffer(self.replay_buffer_path)  # type: ignore[attr-defined]
        set_random_states(model, self.state()["random"])


def _episodes_until(text: str, written_at: float | None) -> tuple[str, list[list[str]], int] | None:
    """
    :param text: a monitor file: a ``#{json}`` header line, the column names, one row per episode
    :param written_at: keep the episodes that ended by then (None: all)
    :return: the header line, the rows to keep (a torn row, as a killed process leaves, is dropped) and the number
        dropped; None when the header or the column names cannot be read
    """
    header, _, body = text.partition("\n")
    rows = list(csv.reader(io.StringIO(body)))
    try:
        t_start = float(json.loads(header.removeprefix("#"))["t_start"])
        t_index = rows[0].index("t")
    except (ValueError, KeyError, TypeError, IndexError):
        return None
    columns, kept = rows[0], [rows[0]]
    for row in rows[1:]:
        try:
            ended = t_start + float(row[t_index])
        except (ValueError, IndexError):
            continue
        if len(row) == len(columns) and (written_at is None or ended <= written_at):
            kept.append(row)
    return header + "\n", kept, len(rows) - len(kept)


def _write_rows(path: Path, header: str, rows: list[list[str]]) -> None:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    path.write_text(header + buffer.getvalue())


def set_aside_monitor_files(folder: Path, step: int, written_at: float | None) -> list[Path]:
    """
    Keep the monitor files of the run's earlier segments beside the one that the resumed run writes, which would
    overwrite them: ``<rank>.monitor.csv`` becomes ``<rank>.until_<step>.monitor.csv``. Every monitor file of the
    folder loses the episodes that ended after the checkpoint was written, since the resume redoes those steps (those
    of an earlier ``until_`` file too, for a resume from an older checkpoint). SB3's ``load_results``, and so the RL
    Zoo's ``plot_train``, read every ``*monitor.csv`` of a folder and order the episodes by time, so the run reads as
    one. A file whose header cannot be read is set aside as it is, with a warning.

    :param folder: the run folder
    :param step: the step of the checkpoint the run resumes from
    :param written_at: when that checkpoint was written (None, for one written before the time was recorded: every
        episode is kept)
    :return: the files written or rewritten
    """
    written: list[Path] = []
    for path in sorted(folder.glob("*.monitor.csv")):
        rank = path.name.removesuffix(".monitor.csv")
        current = rank.isdigit()
        target = path
        if current:
            target = folder / f"{rank}.until_{step}.monitor.csv"
            copy = 1
            while target.exists():
                copy += 1
                target = folder / f"{rank}.until_{step}.{copy}.monitor.csv"
        episodes = _episodes_until(path.read_text(), written_at)
        if episodes is None:
            warnings.warn(f"{path} is no monitor file that can be read: set aside as it is.", stacklevel=2)
            if current:
                path.rename(target)
                written.append(target)
            continue
        header, rows, dropped = episodes
        if len(rows) == 1:
            # No episode ended before the checkpoint
            path.unlink()
        elif current or dropped:
            _write_rows(target, header, rows)
            if current:
                path.unlink()
            written.append(target)
    return written


def _complete(path: Path, hashes: bool = True) -> Checkpoint | None:
    # A checkpoint counts only when its manifest is there and every file it lists has its size and (when a resume reads
    # it) its hash; pruning checks sizes only, so that a save does not read every kept checkpoint again
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        for name, expected in manifest["files"].items():
            file = path / name
            if file.stat().st_size != expected["bytes"] or (hashes and _sha256(file) != expected["sha256"]):
                return None
        return Checkpoint(path, int(manifest["step"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _candidates(folder: Path) -> Iterator[Path]:
    # Newest first, by the step in the name
    paths = [path for path in folder.glob(f"{PREFIX}*") if path.is_dir() and path.name[len(PREFIX) :].isdigit()]
    yield from sorted(paths, key=lambda path: int(path.name[len(PREFIX) :]), reverse=True)


def latest_checkpoint(folder: str | Path, hashes: bool = True) -> Checkpoint | None:
    """
    :param folder: a checkpoint folder, as given to :class:`ResumableCheckpointCallback`
    :param hashes: check every file's hash against the manifest, as a resume must (False: sizes only, enough to list
        or to read a checkpoint's state without reading its replay buffer through)
    :return: its newest complete checkpoint (a torn one, whose files do not match its manifest, is passed over), or
        None when there is none
    """
    folder = Path(folder)
    if not folder.is_dir():
        return None
    for path in _candidates(folder):
        checkpoint = _complete(path, hashes=hashes)
        if checkpoint is not None:
            return checkpoint
    return None


class ResumableCheckpointCallback(CheckpointCallback):
    """
    SB3's ``CheckpointCallback`` with the replay buffer and the VecNormalize statistics, each checkpoint written
    atomically into ``save_path/step_<N>`` with what a resume needs besides: the evaluations so far, the steps of the
    earlier resumes, the random states and, for a model with a history GRU, one record per checkpoint of the RMS
    of its scaled input over the newest transitions (``history_input_scale.jsonl``).

    One process at a time writes a checkpoint folder: from the start of training to its end the callback holds the
    folder's writer lock (:func:`hold_checkpoint_folder`), and another run of the same folder then raises
    :class:`CheckpointFolderInUseError` before it changes anything there.

    A checkpoint is also written when training ends at a step that has none. The ``keep`` newest complete ones are
    kept, so that a torn newest one (a disk that lost its last write) still leaves one to resume from.

    Signals are handled from the start of training to its end (from the main thread only: elsewhere Python cannot
    install a handler, and none is, with a warning). The handler only notes the signal; the checkpoint is written at
    the next step, between two env steps. A signal checkpoint leaves the schedule of the periodic ones and of the
    evaluations as it was. A stop signal repeated at least :attr:`ESCALATE_AFTER` seconds after the first, while that
    one waits for its step (a step that hangs), goes to the previous handler: by default, the process ends. A repeat
    within that time is the same request delivered twice (to a process group, and passed on by a parent) and is
    ignored. If ``learn`` raises, the handlers of before are put back by :meth:`restore_signal_handlers` (and at the
    next training start at the latest).

    :param save_freq: calls of the callback between two checkpoints (``env.step()`` calls: steps / n_envs)
    :param save_path: the checkpoint folder, one per run
    :param eval_callback: the run's ``EvalCallback``, whose evaluations and counter are saved and restored
    :param keep: complete checkpoints to keep
    :param settings: the run's settings (algorithm, env, seed, hyperparameters, ...), recorded in each checkpoint;
        :meth:`restore` refuses a checkpoint written with other ones (None: neither recorded nor checked)
    :param save_signals: signals that write a checkpoint at the next step, after which training goes on
    :param stop_signals: signals that write a checkpoint at the next step and stop training there
        (:attr:`stopped_by` then names the signal)
    :param verbose: 1: print a line per checkpoint
    :param run_folder: the folder of the run's logs (the RL Zoo's run folder), recorded in each checkpoint so that a
        resume writes into it again (:meth:`Checkpoint.run_folder`)
    """

    #: Seconds after which a repeated stop signal is a second request, not the first one delivered twice
    ESCALATE_AFTER = 2.0

    def __init__(
        self,
        save_freq: int,
        save_path: str | Path,
        eval_callback: EvalCallback | None = None,
        keep: int = 2,
        settings: dict[str, Any] | None = None,
        save_signals: Sequence[int] = (),
        stop_signals: Sequence[int] = (),
        verbose: int = 0,
        run_folder: str | Path | None = None,
    ):
        if save_freq < 1:
            raise ValueError(f"save_freq must be at least 1, got {save_freq}: pass the calls between two checkpoints.")
        if keep < 1:
            raise ValueError(f"keep must be at least 1, got {keep}: a resume needs one complete checkpoint.")
        both = set(save_signals) & set(stop_signals)
        if both:
            names = ", ".join(signal.Signals(number).name for number in sorted(both))
            raise ValueError(f"{names} is both in save_signals and in stop_signals: give each signal one of the two.")
        super().__init__(save_freq, str(save_path), save_replay_buffer=True, save_vecnormalize=True, verbose=verbose)
        self.eval_callback = eval_callback
        self.keep = keep
        self.settings = None if settings is None else normalise_settings(settings)
        self.run_folder = None if run_folder is None else str(run_folder)
        self.save_signals = tuple(signal.Signals(number) for number in save_signals)
        self.stop_signals = tuple(signal.Signals(number) for number in stop_signals)
        #: The stop signal that ended training after its checkpoint, None when training ran its course
        self.stopped_by: signal.Signals | None = None
        self._received: signal.Signals | None = None
        self._received_at = 0.0
        self._previous_handlers: dict[signal.Signals, Any] = {}
        self._restored_n_envs: int | None = None
        self.resumed_at: list[int] = []
        self.history_input_records: list[dict[str, Any]] = []
        # Wall time of the earlier segments of the run, up to the checkpoint each resumed from
        self.seconds_before = 0.0
        self._started = time.monotonic()
        self._staging: Path | None = None
        self._last_saved_step = -1
        self._holds_lock = False

    def restore(self, checkpoint: Checkpoint) -> None:
        """
        Go on from ``checkpoint``: the evaluations so far, the step counters of this callback and of the evaluation
        callback (so that both keep their schedule in steps), the earlier resumes and the input-scale records.

        :param checkpoint: the checkpoint the model was loaded from
        """
        checkpoint.check_settings(self.settings)
        state = checkpoint.state()
        self._restored_n_envs = int(state["n_envs"])
        self.resumed_at = [*state["resumed_at"], checkpoint.step]
        self.history_input_records = checkpoint.history_input_scale()
        self.seconds_before = float(state["seconds"])
        calls = checkpoint.step // state["n_envs"]
        self.n_calls = calls
        self._last_saved_step = checkpoint.step
        if self.eval_callback is not None:
            for name, value in state["evaluations"].items():
                setattr(self.eval_callback, name, value)
            self.eval_callback.n_calls = calls
            self._write_evaluations()

    def _write_evaluations(self) -> None:
        # The restored evaluations on disk at once, as the evaluation callback writes them: a run resumed from its
        # final checkpoint evaluates no more, and must still leave its evaluations.npz
        callback = self.eval_callback
        if callback is None or callback.log_path is None or not callback.evaluations_timesteps:
            return
        successes = {"successes": callback.evaluations_successes} if callback.evaluations_successes else {}
        Path(callback.log_path).parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            callback.log_path,
            timesteps=callback.evaluations_timesteps,
            results=callback.evaluations_results,
            ep_lengths=callback.evaluations_length,
            **successes,
        )

    def _init_callback(self) -> None:
        super()._init_callback()
        if self._restored_n_envs is not None and self._restored_n_envs != self.model.n_envs:
            # The step counters are calls of this callback, one per env.step() of all envs
            raise CheckpointMismatchError(
                f"The checkpoint was written by a run with {self._restored_n_envs} envs; this one has "
                f"{self.model.n_envs}: resume it with {self._restored_n_envs} envs."
            )
        # Before anything in the folder changes: the staging folders below are another live process's otherwise. A lock
        # this callback takes is let go when training ends; one the process held before (train.py's) is kept
        self._holds_lock = Path(self.save_path).resolve() not in _writer_locks
        hold_checkpoint_folder(self.save_path)
        # A staging folder left by a killed process is never a checkpoint
        for stale in Path(self.save_path).glob(f"{STAGING}*"):
            shutil.rmtree(stale, ignore_errors=True)

    def _checkpoint_path(self, checkpoint_type: str = "", extension: str = "") -> str:
        assert self._staging is not None
        names = {"": MODEL, "replay_buffer_": REPLAY_BUFFER, "vecnormalize_": VEC_NORMALIZE}
        return str(self._staging / names[checkpoint_type])

    def _on_training_start(self) -> None:
        self._started = time.monotonic()
        self.stopped_by = None
        self._received = None
        # Left installed by a learn() that raised: the handlers of before that one are the ones to keep
        self.restore_signal_handlers()
        numbers = (*self.save_signals, *self.stop_signals)
        if numbers and threading.current_thread() is not threading.main_thread():
            warnings.warn(
                "ResumableCheckpointCallback: training runs outside the main thread, where Python cannot install "
                "signal handlers: save_signals and stop_signals are not handled in this run.",
                stacklevel=2,
            )
            return
        for number in numbers:
            previous = signal.signal(number, self._note_signal)
            # None: a handler installed outside Python, which cannot be put back; ours: never the one to go back to
            unusable = previous is None or previous == self._note_signal
            self._previous_handlers[number] = signal.SIG_DFL if unusable else previous

    def _note_signal(self, number: int, frame: FrameType | None) -> None:
        received = signal.Signals(number)
        if self._received in self.stop_signals and received in self.stop_signals:
            if time.monotonic() - self._received_at < self.ESCALATE_AFTER:
                return
            # A second stop request while the first waits for its step: the previous handler's way, by default an exit
            self.restore_signal_handlers()
            signal.raise_signal(received)
            return
        # A stop signal outranks a save signal that came before it in the same step
        if self._received not in self.stop_signals:
            self._received = received
            self._received_at = time.monotonic()

    def restore_signal_handlers(self) -> None:
        """
        Put back the signal handlers of before training started (done when training ends; call it after a ``learn``
        that raised, whose end SB3 does not signal to callbacks).
        """
        for number, handler in self._previous_handlers.items():
            signal.signal(number, handler)
        self._previous_handlers.clear()

    def _on_step(self) -> bool:
        # Python runs signal handlers between bytecodes of the main thread: none runs inside this tuple swap
        received, self._received = self._received, None
        if received is not None or self.n_calls % self.save_freq == 0:
            checkpoint = self.save()
            if received is not None:
                print(f"{received.name}: checkpoint at step {checkpoint.step}: {checkpoint.path}", flush=True)
        if received in self.stop_signals:
            self.stopped_by = received
            return False
        return True

    def stopped_when_training_failed(self) -> bool:
        """
        After a ``learn`` that raised: was a stop signal waiting for its step? Then the error is most likely the
        signal's too (a ``SubprocVecEnv``'s workers, in the signalled process group, end at once, and the next env
        step fails), and the stop goes on as at a step: a checkpoint as of the last completed step, the lock let go,
        the handlers put back, :attr:`stopped_by` set. Safe to call after training ended normally too.

        :return: whether training was stopped by a stop signal (False: the error is not the stop's, and stands)
        """
        if self.stopped_by is None and self._received not in self.stop_signals:
            return False
        # A callback before this one (an evaluation on envs that ended too) may have failed in the step this one did
        # not get to: the checkpoint is of the model's step, with this callback's counters where that step puts them
        if self.model.num_timesteps != self.num_timesteps:
            self.n_calls += (self.model.num_timesteps - self.num_timesteps) // self.model.n_envs
            self.num_timesteps = self.model.num_timesteps
        self.on_training_end()
        return True

    def _on_training_end(self) -> None:
        try:
            if self.num_timesteps != self._last_saved_step:
                self.save()
        finally:
            self.restore_signal_handlers()
            if self._holds_lock:
                release_checkpoint_folder(self.save_path)
                self._holds_lock = False
            # A stop asked for after the last step (during the last update or the final save) is still a stop
            if self.stopped_by is None and self._received in self.stop_signals:
                self.stopped_by = self._received

    def save(self) -> Checkpoint:
        """
        Write a checkpoint of the model now.

        :return: the checkpoint
        """
        folder = Path(self.save_path)
        folder.mkdir(parents=True, exist_ok=True)
        step = self.num_timesteps
        self._staging = folder / f"{STAGING}{PREFIX}{step}-{os.getpid()}"
        shutil.rmtree(self._staging, ignore_errors=True)
        self._staging.mkdir()
        # SB3's writes, into the staging folder (the counter is a multiple of save_freq here, or 0 at the end)
        n_calls, self.n_calls = self.n_calls, 0
        try:
            super()._on_step()
        finally:
            self.n_calls = n_calls
        record = self._history_input_record()
        if record is not None:
            self.history_input_records.append(record)
            lines = "".join(json.dumps(line) + "\n" for line in self.history_input_records)
            (self._staging / HISTORY_INPUT_SCALE).write_text(lines)
        state = {
            "step": step,
            "n_envs": self.model.n_envs,
            "settings": self.settings,
            "resumed_at": list(self.resumed_at),
            "seconds": self.seconds_before + time.monotonic() - self._started,
            "evaluations": self._evaluations(),
            "random": random_states(self.model),
            "run_folder": self.run_folder,
            # When: what the run logged after this moment (episodes in its monitor files) a resume from here redoes
            "time": time.time(),
        }
        with open(self._staging / STATE, "wb") as file:
            pickle.dump(state, file)
        files = {path.name: path for path in self._staging.iterdir()}
        for path in files.values():
            _fsync(path)
        manifest = {
            "step": step,
            "files": {name: {"bytes": path.stat().st_size, "sha256": _sha256(path)} for name, path in files.items()},
        }
        (self._staging / MANIFEST).write_text(json.dumps(manifest, indent=1))
        _fsync(self._staging / MANIFEST)
        final = folder / f"{PREFIX}{step}"
        shutil.rmtree(final, ignore_errors=True)
        os.replace(self._staging, final)
        _fsync(folder)
        self._staging = None
        self._last_saved_step = step
        self._prune(folder)
        if self.verbose >= 1:
            print(f"Checkpoint at step {step}: {final}")
        return Checkpoint(final, step)

    def _prune(self, folder: Path) -> None:
        complete = 0
        for path in _candidates(folder):
            if complete >= self.keep:
                shutil.rmtree(path, ignore_errors=True)
            elif _complete(path, hashes=False) is not None:
                complete += 1

    def _evaluations(self) -> dict[str, Any]:
        if self.eval_callback is None:
            return {}
        names = _EVALUATIONS + _EVAL_SCALARS
        return {name: getattr(self.eval_callback, name) for name in names if hasattr(self.eval_callback, name)}

    def _history_input_record(self) -> dict[str, Any] | None:
        measure = getattr(self.model, "history_input_rms", None)
        if measure is None:
            return None
        record = measure(HISTORY_INPUT_TRANSITIONS)
        return None if record is None else {"step": self.num_timesteps, **record}
