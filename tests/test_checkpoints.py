"""Resumable checkpoints: atomic writes, torn ones passed over, resumes through the API, train.py and run.py."""

import contextlib
import fcntl
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import load_results
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl import MVRL
from sb3_mvrl.common import checkpoints
from sb3_mvrl.common.checkpoints import (
    CheckpointFolderInUseError,
    CheckpointMismatchError,
    ResumableCheckpointCallback,
    hold_checkpoint_folder,
    latest_checkpoint,
    set_aside_monitor_files,
)

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import run  # noqa: E402

TINY = {"learning_starts": 100, "buffer_size": 2_000, "policy_kwargs": {"net_arch": [16]}}


def _model(env, seed: int = 1) -> MVRL:
    return MVRL("MlpMultiViewPolicy", env, seed=seed, **TINY)


def _env(normalize: bool = False):
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=1)
    return VecNormalize(env, norm_reward=False) if normalize else env


def test_a_checkpoint_holds_what_a_resume_needs(tmp_path: Path):
    env = _env(normalize=True)
    # The evaluation callback keeps its lists when it has a log path
    eval_callback = EvalCallback(_env(normalize=True), eval_freq=100, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
    folder = tmp_path / "checkpoint"
    callback = ResumableCheckpointCallback(150, folder, eval_callback=eval_callback)
    model = _model(env)
    model.learn(300, callback=[eval_callback, callback])
    checkpoint = latest_checkpoint(folder)
    assert checkpoint is not None and checkpoint.step == 300
    # The two newest complete ones are kept, nothing staged is left
    assert sorted(path.name for path in folder.iterdir()) == [checkpoints.WRITER_LOCK, "step_150", "step_300"]
    names = {path.name for path in checkpoint.path.iterdir()}
    assert names == {
        "model.zip",
        "replay_buffer.pkl",
        "vecnormalize.pkl",
        "state.pkl",
        "manifest.json",
        "history_input_scale.jsonl",
    }
    state = checkpoint.state()
    assert state["step"] == 300 and state["resumed_at"] == [] and state["n_envs"] == 1
    assert state["evaluations"]["evaluations_timesteps"] == [100, 200, 300]
    # One input-scale record per checkpoint, one RMS per observed dimension, the scaled one the raw over the divisor
    records = checkpoint.history_input_scale()
    assert [record["step"] for record in records] == [150, 300]
    for record in records:
        assert len(record["raw_rms"]) == len(record["divisor"]) == len(record["scaled_rms"]) == 3
        np.testing.assert_allclose(np.array(record["raw_rms"]) / record["divisor"], record["scaled_rms"], rtol=1e-5)
    # The record reads the newest transitions as the samples are, normalised by the statistics of then
    loaded = checkpoint.load(MVRL, _env())
    assert records[-1] == {"step": 300, **loaded.history_input_rms(10_000)} and records[-1]["transitions"] == 299
    observations = loaded.replay_buffer.newest_observations(10_000, loaded.get_vec_normalize_env())
    np.testing.assert_allclose(np.sqrt((observations**2).mean(axis=0)), records[-1]["raw_rms"], rtol=1e-5)
    # The statistics saved are those of the checkpoint's step (VecNormalize updates in step(), before the callbacks)
    assert np.array_equal(loaded.get_vec_normalize_env().obs_rms.mean, model.get_vec_normalize_env().obs_rms.mean)


def test_a_torn_checkpoint_is_passed_over(tmp_path: Path):
    callback = ResumableCheckpointCallback(100, tmp_path)
    _model(_env()).learn(200, callback=callback)
    newest = tmp_path / "step_200" / "replay_buffer.pkl"
    # Half a file, as a machine that lost power mid-write would leave it
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    assert latest_checkpoint(tmp_path).step == 100
    # A checkpoint without its manifest (written last) is not one either
    (tmp_path / "step_100" / "manifest.json").unlink()
    assert latest_checkpoint(tmp_path) is None
    # Nor a staging folder that a killed process left, which the next run clears
    (tmp_path / ".partial-step_300-1").mkdir()
    assert latest_checkpoint(tmp_path) is None
    ResumableCheckpointCallback(100, tmp_path).init_callback(_model(_env()))
    assert not (tmp_path / ".partial-step_300-1").exists()


def test_resume_through_the_api_keeps_the_schedule_and_the_windows(tmp_path: Path):
    def callbacks() -> tuple[EvalCallback, ResumableCheckpointCallback]:
        eval_callback = EvalCallback(_env(), eval_freq=100, n_eval_episodes=1, log_path=str(tmp_path / "eval"), verbose=0)
        return eval_callback, ResumableCheckpointCallback(250, tmp_path / "checkpoint", eval_callback=eval_callback)

    eval_callback, callback = callbacks()
    _model(_env()).learn(250, callback=[eval_callback, callback])
    checkpoint = latest_checkpoint(tmp_path / "checkpoint")
    assert checkpoint.step == 250
    saved = checkpoint.state()
    # The documented resume: a new process builds the same env and callbacks, loads, restores, learns the rest
    eval_callback, callback = callbacks()
    model = checkpoint.load(MVRL, _env())
    callback.restore(checkpoint)
    assert model.num_timesteps == 250
    # The random states are back as they were at the checkpoint, after loading reseeded them
    assert th.equal(th.get_rng_state(), saved["random"]["torch"])
    assert np.array_equal(np.random.get_state()[1], saved["random"]["numpy"][1])
    model.learn(500 - model.num_timesteps, callback=[eval_callback, callback], reset_num_timesteps=False)
    assert model.num_timesteps == 500
    # Every evaluation once, on the uninterrupted schedule (100, ..., 500), not restarted at the resume
    assert eval_callback.evaluations_timesteps == [100, 200, 300, 400, 500]
    final = latest_checkpoint(tmp_path / "checkpoint")
    assert final.step == 500 and final.resumed_at() == [250]
    # The windows: each stored transition of before the stop rebuilds exactly the window it had in the checkpoint, and
    # the first one after the resume starts a new episode, reaching back into none of the steps the envs did not take
    before = MVRL.load(checkpoint.model_path, buffer_size=2_000)
    before.load_replay_buffer(checkpoint.replay_buffer_path, truncate_last_traj=False)
    checkpoint_buffer = before.replay_buffer
    stored = checkpoint_buffer.size()
    assert stored == 249
    inds = np.arange(stored)
    zeros = np.zeros(stored, dtype=int)
    old = checkpoint_buffer.get_samples(inds, zeros)
    new = model.replay_buffer.get_samples(inds, zeros)
    for name in ("history_observations", "history_actions", "history_mask", "observations", "actions"):
        assert th.equal(getattr(old, name), getattr(new, name)), name
    resumed = model.replay_buffer.get_samples(np.array([stored]), np.zeros(1, dtype=int))
    assert model.replay_buffer.episode_steps[stored, 0] == 0
    assert resumed.history_mask.sum() == 0 and resumed.history_observations.abs().sum() == 0
    # And the next one's window holds that first step only
    following = model.replay_buffer.get_samples(np.array([stored + 1]), np.zeros(1, dtype=int))
    assert following.history_mask.sum() == 1


def test_an_sb3_algorithm_resumes_too(tmp_path: Path):
    # TD3, the oracle of the benchmark: no history, so no input-scale records
    callback = ResumableCheckpointCallback(100, tmp_path)
    TD3("MlpPolicy", _env(), learning_starts=50, buffer_size=1_000, seed=1, policy_kwargs={"net_arch": [16]}).learn(
        200, callback=callback
    )
    checkpoint = latest_checkpoint(tmp_path)
    assert checkpoint.history_input_scale() == []
    saved = checkpoint.state()
    model = checkpoint.load(TD3, _env())
    assert model.num_timesteps == 200 and model.replay_buffer.size() == 199
    # Restored and trained on as MVRL is: the random states back, the schedule and the resume recorded
    callback = ResumableCheckpointCallback(100, tmp_path)
    callback.restore(checkpoint)
    assert th.equal(th.get_rng_state(), saved["random"]["torch"])
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(300 - model.num_timesteps, callback=callback, reset_num_timesteps=False)
    assert model.num_timesteps == 300 and model.replay_buffer.size() == 299
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    final = latest_checkpoint(tmp_path)
    assert final.step == 300 and final.resumed_at() == [200]


def test_the_callback_refuses_settings_that_cannot_resume(tmp_path: Path):
    with pytest.raises(ValueError, match="^save_freq must be at least 1, got 0"):
        ResumableCheckpointCallback(0, tmp_path)
    with pytest.raises(ValueError, match="^keep must be at least 1, got 0"):
        ResumableCheckpointCallback(10, tmp_path, keep=0)
    with pytest.raises(ValueError, match="SIGUSR2 is both"):
        ResumableCheckpointCallback(10, tmp_path, save_signals=[signal.SIGUSR2], stop_signals=[signal.SIGUSR2])


def test_a_resume_with_other_settings_is_refused_before_training(tmp_path: Path):
    settings = {"algo": "mvrl", "seed": 1, "hyperparams": {"learning_starts": 100, "net_arch": [16]}}
    _model(_env()).learn(100, callback=ResumableCheckpointCallback(100, tmp_path, settings=settings))
    checkpoint = latest_checkpoint(tmp_path)
    assert checkpoint.settings() == settings
    # The same settings, in another order and as a tuple where JSON has a list, resume
    same = {"hyperparams": {"net_arch": (16,), "learning_starts": 100}, "seed": 1, "algo": "mvrl"}
    ResumableCheckpointCallback(100, tmp_path, settings=same).restore(checkpoint)
    other = {"algo": "mvrl", "seed": 2, "hyperparams": {"learning_starts": 100, "net_arch": [16], "tau": 0.1}}
    with pytest.raises(CheckpointMismatchError) as error:
        ResumableCheckpointCallback(100, tmp_path, settings=other).restore(checkpoint)
    message = str(error.value)
    assert "seed: 1 in the checkpoint, 2 now" in message and "hyperparams.tau: unset in the checkpoint, 0.1 now" in message
    assert "learning_starts" not in message and str(tmp_path) in message
    # A run that records no settings checks none, and a checkpoint that has none (written before they were recorded)
    # is not checked either
    ResumableCheckpointCallback(100, tmp_path).restore(checkpoint)
    unrecorded = tmp_path / "unrecorded"
    _model(_env()).learn(100, callback=ResumableCheckpointCallback(100, unrecorded))
    assert latest_checkpoint(unrecorded).settings() is None
    ResumableCheckpointCallback(100, unrecorded, settings=other).restore(latest_checkpoint(unrecorded))
    # Another number of envs is refused when training starts, before a step: the counters are in calls, not steps
    # (MVRL's buffer refuses it on loading already; SB3's TD3 loads it)
    folder = tmp_path / "td3"
    td3 = TD3("MlpPolicy", _env(), learning_starts=50, buffer_size=1_000, seed=1, policy_kwargs={"net_arch": [16]})
    td3.learn(100, callback=ResumableCheckpointCallback(100, folder))
    callback = ResumableCheckpointCallback(100, folder)
    callback.restore(latest_checkpoint(folder))
    td3 = latest_checkpoint(folder).load(TD3, make_vec_env("Pendulum-v1", n_envs=2, seed=1))
    with pytest.raises(CheckpointMismatchError, match="with 1 envs; this one has 2"):
        td3.learn(100, callback=callback, reset_num_timesteps=False)
    assert td3.num_timesteps == 100


def test_settings_are_stored_as_the_same_plain_values_in_every_process():
    class Option:
        pass

    settings = {
        "views": {"present", "history", "future"},
        "activation_fn": th.nn.ReLU,
        "schedule": np.float32(0.5),
        "sizes": np.array([400, 300]),
        "net_arch": (400, 300),
        "option": Option(),
        3: "an int key",
    }
    plain = checkpoints.normalise_settings(settings)
    # Sets sorted (their order changes with the hash seed), classes by name, an instance by its type, not its address
    assert plain["views"] == ["future", "history", "present"]
    assert plain["activation_fn"] == "torch.nn.modules.activation.ReLU"
    assert plain["schedule"] == 0.5 and plain["sizes"] == [400, 300] and plain["net_arch"] == [400, 300]
    assert plain["option"].endswith("Option") and "0x" not in plain["option"] and plain["3"] == "an int key"
    assert checkpoints.normalise_settings(plain) == plain
    # The same settings in another process, with another hash seed, store the same values
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); from sb3_mvrl.common.checkpoints import normalise_settings; "
        "print(json.dumps(normalise_settings({'views': {'present', 'history', 'future', 'a', 'b', 'c'}})))"
    )
    outputs = {
        subprocess.run(
            [sys.executable, "-c", code, str(ROOT)],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "PYTHONHASHSEED": seed},
        ).stdout
        for seed in ("1", "2", "3")
    }
    assert len(outputs) == 1


class _SendSignal(BaseCallback):
    """Sends this process a signal at the given steps, as a user or a scheduler would."""

    def __init__(self, signals: dict[int, signal.Signals]):
        super().__init__()
        self.signals = signals

    def _on_step(self) -> bool:
        if self.num_timesteps in self.signals:
            os.kill(os.getpid(), self.signals[self.num_timesteps])
        return True


def test_signals_write_a_checkpoint_now_and_a_stop_signal_ends_training_after_it(tmp_path: Path):
    def callbacks() -> tuple[EvalCallback, ResumableCheckpointCallback]:
        eval_callback = EvalCallback(_env(), eval_freq=100, n_eval_episodes=1, log_path=str(tmp_path / "eval"), verbose=0)
        checkpoint = ResumableCheckpointCallback(
            100, tmp_path / "checkpoint", eval_callback, keep=10, save_signals=[signal.SIGUSR1], stop_signals=[signal.SIGUSR2]
        )
        return eval_callback, checkpoint

    before = signal.getsignal(signal.SIGUSR1), signal.getsignal(signal.SIGUSR2)
    eval_callback, callback = callbacks()
    model = _model(_env())
    model.learn(1_000, callback=[_SendSignal({150: signal.SIGUSR1, 260: signal.SIGUSR2}), eval_callback, callback])
    # SIGUSR1 wrote a checkpoint at its step and training went on; SIGUSR2 wrote one and stopped training there
    assert model.num_timesteps == 260 and callback.stopped_by == signal.SIGUSR2
    steps = sorted(int(path.name.removeprefix("step_")) for path in (tmp_path / "checkpoint").glob("step_*"))
    assert steps == [100, 150, 200, 260]
    # The handlers of before are back once training ends
    assert (signal.getsignal(signal.SIGUSR1), signal.getsignal(signal.SIGUSR2)) == before
    # The resume keeps the periodic schedules: evaluations and checkpoints at multiples of 100, each evaluation once
    checkpoint = latest_checkpoint(tmp_path / "checkpoint")
    eval_callback, callback = callbacks()
    model = checkpoint.load(MVRL, _env())
    callback.restore(checkpoint)
    model.learn(500 - model.num_timesteps, callback=[eval_callback, callback], reset_num_timesteps=False)
    assert callback.stopped_by is None and model.num_timesteps == 500
    assert eval_callback.evaluations_timesteps == [100, 200, 300, 400, 500]
    steps = sorted(int(path.name.removeprefix("step_")) for path in (tmp_path / "checkpoint").glob("step_*"))
    assert steps == [100, 150, 200, 260, 300, 400, 500]
    assert latest_checkpoint(tmp_path / "checkpoint").resumed_at() == [260]


TRAIN = [
    *("--algo", "mvrl", "--env", "Pendulum-v1", "--seed", "1", "-n", "600"),
    *("--eval-freq", "100", "--eval-episodes", "1", "--n-eval-envs", "1", "--log-interval", "-1", "--num-threads", "1"),
    # A normalize dict, which the RL Zoo writes gamma into after reading it: the resume must still match
    *("--hyperparams", "learning_starts:100", "buffer_size:1000", "policy_kwargs:dict(net_arch=[16])"),
    "normalize:dict(norm_obs=True,norm_reward=False)",
]


def _train(tmp_path: Path, name: str, *extra: str) -> np.ndarray:
    command = [sys.executable, str(ROOT / "train.py"), *TRAIN, "-f", str(tmp_path / name), *extra]
    subprocess.run(command, check=True, capture_output=True, cwd=tmp_path)
    return np.load(_run_folder(tmp_path, name) / "evaluations.npz")["timesteps"]


def _run_folder(tmp_path: Path, name: str) -> Path:
    (run_folder,) = sorted((tmp_path / name / "mvrl").glob("Pendulum-v1_*"))[-1:]
    return run_folder


def _observation_count(run_folder: Path) -> float:
    """The number of observations that the run's saved VecNormalize statistics have seen."""
    with open(run_folder / "Pendulum-v1" / "vecnormalize.pkl", "rb") as file:
        return float(pickle.load(file).obs_rms.count)


def test_train_py_resumes_with_vec_normalize(tmp_path: Path):
    folder = tmp_path / "checkpoint"
    uninterrupted = _train(tmp_path, "plain")
    # With the RL Zoo's own checkpoints too (--save-freq), whose schedule the resume must keep
    resume = ("--checkpoint-freq", "300", "--checkpoint-dir", str(folder), "--save-freq", "200")
    _train(tmp_path, "first", *resume)
    # As if the run had stopped after its first checkpoint
    shutil.rmtree(folder / "step_600")
    assert latest_checkpoint(folder).step == 300
    assert (latest_checkpoint(folder).vec_normalize_path).is_file()
    resumed = _train(tmp_path, "second", *resume)
    # The RL Zoo's checkpoints after the resume are at the steps of the uninterrupted schedule (every 200 steps)
    saved = sorted(int(path.name.split("_")[2]) for path in _run_folder(tmp_path, "second").glob("rl_model_*_steps.zip"))
    assert saved == [400, 600]
    assert list(resumed) == list(uninterrupted) == [100, 200, 300, 400, 500, 600]
    assert latest_checkpoint(folder).resumed_at() == [300]
    # The normalisation went on from the checkpoint's statistics: they have seen the whole run's observations, as the
    # uninterrupted run's have (the resume's reset adds one), not only the 300 steps after the resume
    plain_count = _observation_count(_run_folder(tmp_path, "plain"))
    assert plain_count > 600 and abs(_observation_count(_run_folder(tmp_path, "second")) - plain_count) <= 1
    # Killed after its final checkpoint, before its results were taken: run again, it trains no step and still leaves
    # the whole run's evaluations
    assert latest_checkpoint(folder).step == 600
    assert list(_train(tmp_path, "again", "--checkpoint-freq", "300", "--checkpoint-dir", str(folder))) == list(uninterrupted)
    with pytest.raises(subprocess.CalledProcessError) as error:
        _train(tmp_path, "third", "--checkpoint-freq", "300")
    assert b"--checkpoint-dir" in error.value.stderr
    # And the other way round: a folder without a frequency would get no checkpoint
    with pytest.raises(subprocess.CalledProcessError) as error:
        _train(tmp_path, "fourth", "--checkpoint-dir", str(tmp_path / "elsewhere"))
    assert b"--checkpoint-dir needs --checkpoint-freq" in error.value.stderr


def test_train_py_with_subprocess_envs_stops_after_a_checkpoint_at_sigterm_to_its_group(tmp_path: Path):
    # A scheduler's or timeout's SIGTERM reaches the whole group: the SubprocVecEnv's workers end at once, and the
    # main process's next env step fails before a step can write the stop's checkpoint
    folder = tmp_path / "checkpoint"
    command = [sys.executable, str(ROOT / "train.py"), *TRAIN, "-f", str(tmp_path / "logs"), "--vec-env", "subproc"]
    command += ["--checkpoint-freq", "300", "--checkpoint-dir", str(folder)]
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True, cwd=tmp_path
    )
    try:
        _wait_for(lambda: latest_checkpoint(folder) is not None, seconds=300)
        os.killpg(process.pid, signal.SIGTERM)
        _, stderr = process.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    # Stopped, not failed, and the checkpoint is that of the step it stopped at
    assert process.returncode == 128 + signal.SIGTERM, stderr[-2000:]
    step = latest_checkpoint(folder).step
    assert 300 <= step < 600 and f"SIGTERM: stopped at step {step} after a checkpoint" in stderr


def test_train_py_resumes_in_its_own_run_folder_and_keeps_the_earlier_episodes(tmp_path: Path):
    folder, logs = tmp_path / "checkpoint", tmp_path / "logs"
    command = [sys.executable, str(ROOT / "train.py"), *TRAIN, "-f", str(logs), "--checkpoint-freq", "300"]
    command += ["--checkpoint-dir", str(folder)]
    subprocess.run(command, check=True, capture_output=True, cwd=tmp_path)
    run_folder = logs / "mvrl" / "Pendulum-v1_1"
    assert latest_checkpoint(folder).run_folder() == run_folder.resolve()
    # Pendulum's episodes are 200 steps: three ended, at 200, 400 and 600. As if the run had stopped after the
    # checkpoint at 300: the resume redoes the steps after it, so the episodes that ended at 400 and 600 go
    shutil.rmtree(folder / "step_600")
    subprocess.run(command, check=True, capture_output=True, cwd=tmp_path)
    # The same command goes on in the same folder: no second run folder, the model and every evaluation in it
    assert sorted(path.name for path in (logs / "mvrl").iterdir()) == ["Pendulum-v1_1"]
    assert (run_folder / "Pendulum-v1.zip").is_file()
    assert list(np.load(run_folder / "evaluations.npz")["timesteps"]) == [100, 200, 300, 400, 500, 600]
    # The first segment's episodes up to the checkpoint, then the resumed one's (it restarts the cut episode at 300,
    # which ends at 500), read as one run by SB3's load_results and so by the RL Zoo's plot_train
    assert sorted(path.name for path in run_folder.glob("*monitor.csv")) == ["0.monitor.csv", "0.until_300.monitor.csv"]
    episodes = load_results(str(run_folder))
    assert list(episodes["l"]) == [200, 200] and episodes["t"].is_monotonic_increasing
    # A resume that is refused changes nothing in the run folder
    before = {path.name: path.read_bytes() for path in run_folder.iterdir() if path.is_file()}
    other = [*command, "--hyperparams", "learning_starts:50", "buffer_size:1000", "policy_kwargs:dict(net_arch=[16])"]
    assert subprocess.run(other, capture_output=True, cwd=tmp_path).returncode != 0
    assert {path.name: path.read_bytes() for path in run_folder.iterdir() if path.is_file()} == before
    # Resumed with another log folder (-f), the run goes on in a new run folder there
    shutil.rmtree(folder / "step_600")
    at = command.index("-f") + 1
    subprocess.run([*command[:at], str(tmp_path / "other"), *command[at + 1 :]], check=True, capture_output=True, cwd=tmp_path)
    assert list(np.load(tmp_path / "other" / "mvrl" / "Pendulum-v1_1" / "evaluations.npz")["timesteps"])[-1] == 600
    assert (run_folder / "0.monitor.csv").is_file()
    # A folder of that name that is not this run's (its logs removed, the number taken by another run): a new one
    shutil.rmtree(logs)
    subprocess.run([*command[:-4], "--seed", "2"], check=True, capture_output=True, cwd=tmp_path)
    foreign = {path.name: path.read_bytes() for path in run_folder.iterdir() if path.is_file()}
    shutil.rmtree(folder / "step_600")
    subprocess.run(command, check=True, capture_output=True, cwd=tmp_path)
    assert sorted(path.name for path in (logs / "mvrl").iterdir()) == ["Pendulum-v1_1", "Pendulum-v1_2"]
    assert {path.name: path.read_bytes() for path in run_folder.iterdir() if path.is_file()} == foreign
    assert list(np.load(logs / "mvrl" / "Pendulum-v1_2" / "evaluations.npz")["timesteps"]) == [100, 200, 300, 400, 500, 600]
    help_text = subprocess.run([sys.executable, str(ROOT / "train.py"), "-h"], capture_output=True, text=True, cwd=tmp_path)
    assert "--checkpoint-freq" in help_text.stdout and "--algo" in help_text.stdout


def test_set_aside_monitor_files_drops_the_episodes_after_the_checkpoint(tmp_path: Path):
    header = '#{"t_start": 1000.0, "env_id": "Pendulum-v1"}\n'
    (tmp_path / "0.monitor.csv").write_text(header + "r,l,t\n-1.0,200,5.0\n-2.0,200,15.0\n")
    # An info_keywords column whose value holds a comma and a newline, and a row torn by a killed process
    (tmp_path / "1.monitor.csv").write_text(header + 'r,l,t,note\n-3.0,200,4.0,"a,\nb"\n-5.0,20')
    # A segment that started after the checkpoint (a resume killed before its first checkpoint): nothing is kept
    (tmp_path / "2.monitor.csv").write_text(header.replace("1000.0", "1020.0") + "r,l,t\n-4.0,200,1.0\n")
    # An earlier segment's file, from a resume after a later checkpoint than the one resumed from now
    (tmp_path / "0.until_500.monitor.csv").write_text(header + "r,l,t\n-6.0,200,8.0\n-7.0,200,12.0\n")
    (tmp_path / "3.monitor.csv").write_text("")
    with pytest.warns(UserWarning, match="3.monitor.csv is no monitor file that can be read"):
        written = set_aside_monitor_files(tmp_path, 300, written_at=1010.0)
    assert sorted(path.name for path in written) == [
        "0.until_300.monitor.csv",
        "0.until_500.monitor.csv",
        "1.until_300.monitor.csv",
        "3.until_300.monitor.csv",
    ]
    assert (tmp_path / "0.until_300.monitor.csv").read_text() == header + "r,l,t\n-1.0,200,5.0\n"
    assert (tmp_path / "0.until_500.monitor.csv").read_text() == header + "r,l,t\n-6.0,200,8.0\n"
    assert (tmp_path / "1.until_300.monitor.csv").read_text() == header + 'r,l,t,note\n-3.0,200,4.0,"a,\nb"\n'
    assert sorted(path.name for path in tmp_path.iterdir()) == sorted(path.name for path in written)
    # Written before checkpoints recorded their time: every episode is kept
    (tmp_path / "0.monitor.csv").write_text(header + "r,l,t\n-1.0,200,5.0\n-2.0,200,15.0\n")
    set_aside_monitor_files(tmp_path, 300, written_at=None)
    assert (tmp_path / "0.until_300.2.monitor.csv").read_text() == header + "r,l,t\n-1.0,200,5.0\n-2.0,200,15.0\n"


def test_train_py_refuses_other_settings_and_takes_the_seed_of_its_checkpoint(tmp_path: Path):
    folder = tmp_path / "checkpoint"
    resume = ("--checkpoint-freq", "300", "--checkpoint-dir", str(folder))
    assert list(_train(tmp_path, "first", *resume)) == [100, 200, 300, 400, 500, 600]
    settings = latest_checkpoint(folder).settings()
    assert settings["seed"] == 1 and settings["env"] == "Pendulum-v1" and settings["eval_freq"] == 100
    assert settings["hyperparams"]["learning_starts"] == 100 and "n_timesteps" not in settings["hyperparams"]
    # Without --seed, the RL Zoo would draw one: the resume takes the checkpoint's (a random one would be refused)
    at = TRAIN.index("--seed")
    unseeded = TRAIN[:at] + TRAIN[at + 2 :]
    command = [sys.executable, str(ROOT / "train.py"), *unseeded, "-f", str(tmp_path / "unseeded"), *resume]
    unseeded_run = subprocess.run(command, check=True, capture_output=True, text=True, cwd=tmp_path)
    assert "Seed: 1\n" in unseeded_run.stdout
    # Another hyperparameter is refused, naming it, before anything is trained or written
    other = [*TRAIN, "--hyperparams", "learning_starts:50", "buffer_size:1000", "policy_kwargs:dict(net_arch=[16])"]
    command = [sys.executable, str(ROOT / "train.py"), *other, "-f", str(tmp_path / "other"), *resume]
    refused = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path)
    assert refused.returncode != 0
    assert "hyperparams.learning_starts: 100 in the checkpoint, 50 now" in refused.stderr
    assert "hyperparams.normalize.norm_obs: True in the checkpoint, unset now" in refused.stderr
    assert "gamma" not in refused.stderr
    assert latest_checkpoint(folder).step == 600 and not list((tmp_path / "other").glob("mvrl/*/*.zip"))
    # A longer -n is no other setting: the finished run trains on
    longer = [*TRAIN[: TRAIN.index("-n") + 1], "800", *TRAIN[TRAIN.index("-n") + 2 :]]
    command = [sys.executable, str(ROOT / "train.py"), *longer, "-f", str(tmp_path / "longer"), *resume]
    subprocess.run(command, check=True, capture_output=True, cwd=tmp_path)
    assert latest_checkpoint(folder).step == 800 and latest_checkpoint(folder).resumed_at() == [600]
    (run_folder,) = (tmp_path / "longer" / "mvrl").glob("Pendulum-v1_*")
    assert list(np.load(run_folder / "evaluations.npz")["timesteps"]) == [100, 200, 300, 400, 500, 600, 700, 800]


# Holds a checkpoint folder's writer lock until its stdin closes
HOLD_FOLDER = (
    "import sys; from sb3_mvrl.common.checkpoints import hold_checkpoint_folder; "
    "hold_checkpoint_folder(sys.argv[1]); print('held', flush=True); sys.stdin.read()"
)


def test_one_process_at_a_time_writes_a_checkpoint_folder(tmp_path: Path):
    folder = tmp_path / "checkpoint"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_FOLDER, str(folder)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(CheckpointFolderInUseError, match="Another process writes checkpoints into"):
            hold_checkpoint_folder(folder)
        # The API's callback refuses before it changes anything: the holder's staging folder is left alone
        (folder / f"{checkpoints.STAGING}123").mkdir()
        model = _model(_env())
        with pytest.raises(CheckpointFolderInUseError):
            model.learn(200, callback=ResumableCheckpointCallback(100, folder))
        assert (folder / f"{checkpoints.STAGING}123").is_dir() and latest_checkpoint(folder) is None
        # train.py refuses too, before it looks for a checkpoint or makes a run folder
        command = [sys.executable, str(ROOT / "train.py"), *TRAIN, "-f", str(tmp_path / "logs")]
        command += ["--checkpoint-freq", "300", "--checkpoint-dir", str(folder)]
        refused = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path)
        assert refused.returncode != 0 and "CheckpointFolderInUseError" in refused.stderr
        assert not (tmp_path / "logs").exists()
    finally:
        holder.communicate("")
    # Once the holder has ended, a run writes the folder, and lets go of it when its training ends
    model.learn(200, callback=ResumableCheckpointCallback(100, folder))
    assert latest_checkpoint(folder).step == 200 and not (folder / f"{checkpoints.STAGING}123").exists()
    with open(folder / checkpoints.WRITER_LOCK) as lock:
        # Another open file of the lock: free only if no process, this one included, holds it
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _wait_for(predicate, seconds: float = 120) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def _tiny_job(steps: int, eval_freq: int) -> tuple[run.Job, str]:
    """A tiny MVRL job of the runner, and the Python that builds the same job in a child process."""
    arguments = f"'mvrl', 'Pendulum-v1', 1, {steps}, hyperparams={TINY!r}, suite='resume', eval_freq={eval_freq}"
    return run.Job("mvrl", "Pendulum-v1", 1, steps, hyperparams=TINY, suite="resume", eval_freq=eval_freq), arguments


def test_a_killed_job_resumes_from_its_last_checkpoint(tmp_path: Path):
    job, arguments = _tiny_job(1_200, 200)
    results, logs, folder = tmp_path / "results", tmp_path / "logs", run.checkpoint_folder(job, tmp_path / "results")
    child = (
        "import sys; sys.path.insert(0, sys.argv[1]); import run; from pathlib import Path; "
        f"job = run.Job({arguments}); "
        "run.run_job(job, Path(sys.argv[2]), checkpoint_freq=300, checkpoints=Path(sys.argv[3]))"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", child, str(BENCHMARKS), str(logs), str(results)], start_new_session=True, cwd=tmp_path
    )
    try:
        _wait_for(lambda: latest_checkpoint(folder) is not None)
    finally:
        # SIGKILL to the whole group, train.py included: nothing gets to clean up
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    step = latest_checkpoint(folder).step
    assert step < job.steps
    # The runner takes it over (its listing of a checkpointed job: test_dry_run_shows_the_checkpoint_step)
    assert run.run_local([job], results, logs, n_jobs=1, threads=1, checkpoint_freq=300) == 0
    record = json.loads((results / job.folder / "run.json").read_text())
    assert record["resumed_at"] == [step]
    evaluations = np.load(results / job.folder / "evaluations.npz")["timesteps"]
    assert list(evaluations) == [200, 400, 600, 800, 1000, 1200]
    scale = [json.loads(line) for line in (results / job.folder / checkpoints.HISTORY_INPUT_SCALE).read_text().splitlines()]
    assert [line["step"] for line in scale] == [300, 600, 900, 1200]
    # The finished job's checkpoints are gone; its results stay
    assert not folder.exists() and (results / job.folder / "run.json").is_file()


def test_sigterm_to_run_py_stops_its_jobs_after_a_checkpoint_and_the_rerun_resumes(tmp_path: Path):
    job, arguments = _tiny_job(1_500, 250)
    # A second job, with another name, that must not start after the signal
    after = replace(job, name="after")
    results, logs, folder = tmp_path / "results", tmp_path / "logs", run.checkpoint_folder(job, tmp_path / "results")
    # run.py's own main(), on these two jobs
    child = (
        "import dataclasses, sys; sys.path.insert(0, sys.argv[1]); import run; "
        f"job = run.Job({arguments}); "
        "after = dataclasses.replace(job, name='after'); "
        "run.suite_jobs = lambda suite: [job, after]; "
        "sys.argv = ['run.py', 'smoke', '--jobs', '1', '--results', sys.argv[3], '--logs', sys.argv[2], "
        "'--checkpoint-freq', '500']; "
        "run.main()"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", child, str(BENCHMARKS), str(logs), str(results)],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
        cwd=tmp_path,
    )
    try:
        _wait_for(lambda: latest_checkpoint(folder) is not None)
        # To the whole process group, as a scheduler or a stop sends it: train.py gets it directly and once more from
        # run.py, and still writes a checkpoint at its next step before it exits
        os.killpg(process.pid, signal.SIGTERM)
        stdout, _ = process.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    # Stopped, not finished: the status of a process ended by SIGTERM
    assert process.returncode == 128 + signal.SIGTERM, stdout
    step = latest_checkpoint(folder).step
    # A checkpoint at the step the signal arrived, not only the periodic one at 500
    assert 500 < step < job.steps and step % 500 != 0
    assert f"stopped by SIGTERM, checkpoint at step {step}" in stdout
    assert not (results / job.folder / "run.json").exists()
    # No job started after the signal
    assert not (logs / after.folder).exists() and not (results / after.folder / "run.json").exists()
    assert run.run_local([job], results, logs, n_jobs=1, threads=1, checkpoint_freq=500) == 0
    record = json.loads((results / job.folder / "run.json").read_text())
    assert record["resumed_at"] == [step]
    assert list(np.load(results / job.folder / "evaluations.npz")["timesteps"]) == [250, 500, 750, 1000, 1250, 1500]


class _Child:
    """Stands for a train.py process: records the signals it is sent."""

    def __init__(self) -> None:
        self.signals: list[int] = []

    def send_signal(self, number: int) -> None:
        self.signals.append(number)


def test_run_py_passes_sigusr1_to_checkpointing_jobs_only_and_starts_nothing_after_sigterm(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    checkpointing, plain = _Child(), _Child()
    monkeypatch.setattr(run, "_children", {checkpointing: True, plain: False})
    monkeypatch.setattr(run, "_stopping", run.threading.Event())
    # SIGUSR1 would end a train.py that writes no checkpoints (it installs no handler for it)
    run.forward_signal(signal.SIGUSR1, None)
    assert checkpointing.signals == [signal.SIGUSR1] and plain.signals == []
    run.forward_signal(signal.SIGTERM, None)
    assert checkpointing.signals[-1] == plain.signals[-1] == signal.SIGTERM
    job = run.Job("mvrl", "Pendulum-v1", 1, 1_000, hyperparams=TINY, suite="resume", eval_freq=250)
    with pytest.raises(run.JobStopped, match="not started"):
        run.run_job(job, tmp_path / "logs", checkpoint_freq=500, checkpoints=tmp_path)
    assert not (tmp_path / "logs" / job.folder).exists()


def test_handlers_left_by_a_learn_that_raised_are_put_back_and_a_late_second_stop_escalates(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    class Fails(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 50:
                raise RuntimeError("an error in training")
            return True

    received: list[int] = []
    original = signal.signal(signal.SIGUSR2, lambda number, frame: received.append(number))
    try:
        callback = ResumableCheckpointCallback(1_000, tmp_path, stop_signals=[signal.SIGUSR2])
        model = _model(_env())
        with pytest.raises(RuntimeError, match="an error in training"):
            model.learn(100, callback=[Fails(), callback])
        # SB3 does not end the callbacks of a learn() that raised: ours is still installed
        assert signal.getsignal(signal.SIGUSR2) == callback._note_signal
        # The same request delivered twice at once (to the group and passed on by a parent) is one request
        os.kill(os.getpid(), signal.SIGUSR2)
        os.kill(os.getpid(), signal.SIGUSR2)
        assert received == [] and callback._received == signal.SIGUSR2
        # A second request later, with no step to act on the first: the previous handler's way, which is put back
        monkeypatch.setattr(ResumableCheckpointCallback, "ESCALATE_AFTER", 0.0)
        os.kill(os.getpid(), signal.SIGUSR2)
        _wait_for(lambda: received, seconds=10)
        assert received == [signal.SIGUSR2] and signal.getsignal(signal.SIGUSR2) != callback._note_signal
        # The next learn() installs its handler over the original, not over a stale one of ours, and puts it back
        monkeypatch.setattr(ResumableCheckpointCallback, "ESCALATE_AFTER", 2.0)
        handler = signal.getsignal(signal.SIGUSR2)
        model.learn(100, callback=callback)
        assert signal.getsignal(signal.SIGUSR2) is handler and callback.stopped_by is None
    finally:
        signal.signal(signal.SIGUSR2, original)


class _EnvsEndAtStep(BaseCallback):
    """Stands for an evaluation on SubprocVecEnv workers that a SIGTERM to the group ended: at ``step`` the signal
    arrives and the evaluation's env step fails, before the checkpoint callback's turn."""

    def __init__(self, step: int):
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        if self.num_timesteps == self.step:
            signal.raise_signal(signal.SIGTERM)
            raise EOFError("the env worker ended")
        return True


def test_a_stop_whose_envs_ended_first_writes_the_checkpoint_of_the_models_step(tmp_path: Path):
    callback = ResumableCheckpointCallback(100, tmp_path, stop_signals=[signal.SIGTERM])
    model = _model(_env())
    with pytest.raises(EOFError):
        model.learn(400, callback=[_EnvsEndAtStep(250), callback])
    # Not this callback's step yet (it is after the failing one): still it writes the model's, and notes the stop
    assert callback.stopped_when_training_failed() and callback.stopped_by == signal.SIGTERM
    checkpoint = latest_checkpoint(tmp_path)
    assert checkpoint.step == 250 and checkpoint.load(MVRL, _env()).num_timesteps == 250
    assert checkpoint.state()["step"] == 250 and callback.n_calls == 250
    # The handlers are put back and the folder's lock let go: another writer may take it
    assert signal.getsignal(signal.SIGTERM) != callback._note_signal
    assert tmp_path.resolve() not in checkpoints._writer_locks
    # An error with no stop signal behind it stands
    other = ResumableCheckpointCallback(100, tmp_path / "other", stop_signals=[signal.SIGTERM])
    assert not other.stopped_when_training_failed()


def test_a_checkpoint_at_a_signal_leaves_training_bitwise_as_it_was(tmp_path: Path):
    def trained(*callbacks: BaseCallback) -> dict[str, th.Tensor]:
        model = _model(_env())
        model.learn(300, callback=list(callbacks))
        return model.policy.state_dict()

    signalled = ResumableCheckpointCallback(200, tmp_path / "signalled", keep=10, save_signals=[signal.SIGUSR1])
    with_signal = trained(_SendSignal({150: signal.SIGUSR1}), signalled)
    assert (tmp_path / "signalled" / "step_150").is_dir()
    without = trained(ResumableCheckpointCallback(200, tmp_path / "plain"))
    assert with_signal.keys() == without.keys()
    assert all(th.equal(with_signal[name], without[name]) for name in without)


def test_dry_run_shows_the_checkpoint_step(tmp_path: Path):
    job = run.suite_jobs("long")[0]
    folder = run.checkpoint_folder(job, tmp_path)
    model = _model(_env())
    model.learn(100, callback=ResumableCheckpointCallback(100, folder))
    output = subprocess.run(
        [sys.executable, str(BENCHMARKS / "run.py"), "long", "--dry-run", "--results", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    lines = output.splitlines()
    assert lines[0].startswith("todo (checkpoint at step 100)  long/mvrl/HalfCheetahNoVel-v5_1  1000000 steps")
    assert "todo  long/oracle/HalfCheetah-v5_1" in output and lines[-1] == "0 of 14 done"


def test_ray_backend_resumes_a_checkpointed_job(tmp_path: Path):
    pytest.importorskip("ray")
    job = run.Job("mvrl", "Pendulum-v1", 1, 600, hyperparams=TINY, suite="resume", eval_freq=200)
    results = tmp_path / "results"
    # A checkpoint at step 300, as a stopped worker would have left it on the shared filesystem
    shared = tmp_path / "shared"
    folder = run.checkpoint_folder(job, shared)
    model = _model(make_vec_env("Pendulum-v1", n_envs=1, seed=1))
    model.learn(300, callback=ResumableCheckpointCallback(300, folder))
    failed = run.run_ray([job], results, tmp_path / "logs", 1, None, 1, checkpoint_freq=300, checkpoints=shared)
    assert failed == 0
    record = json.loads((results / job.folder / "run.json").read_text())
    assert record["resumed_at"] == [300] and record["steps"] == 600
    assert list(np.load(results / job.folder / "evaluations.npz")["timesteps"]) == [400, 600]


def _train_py_processes(marker: str) -> list[int]:
    """The pids of the train.py processes whose command line holds ``marker``."""
    pids = []
    for entry in Path("/proc").iterdir():
        with contextlib.suppress(OSError):
            arguments = (entry / "cmdline").read_bytes().split(b"\0")
            if any(argument.endswith(b"train.py") for argument in arguments) and marker.encode() in arguments:
                pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker's train.py through /proc")
def test_a_job_stopped_on_a_ray_worker_is_not_a_failure_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture):
    pytest.importorskip("ray")
    job, _ = _tiny_job(1_200, 200)
    results, shared = tmp_path / "results", tmp_path / "shared"
    folder = run.checkpoint_folder(job, shared)
    stopped: list[int] = []

    def preempt() -> None:
        # As a node's shutdown does: SIGTERM to the worker's train.py alone, once its first checkpoint is written
        _wait_for(lambda: latest_checkpoint(folder) is not None, seconds=300)
        (pid,) = _train_py_processes(str(folder))
        os.kill(pid, signal.SIGTERM)
        stopped.append(pid)

    watcher = threading.Thread(target=preempt, daemon=True)
    watcher.start()
    failed = run.run_ray([job], results, tmp_path / "logs", 1, None, 1, checkpoint_freq=300, checkpoints=shared)
    watcher.join(timeout=10)
    assert stopped, "the worker's train.py was never found"
    step = latest_checkpoint(folder).step
    # Stopped after a checkpoint at the signal's step: not counted as failed, no result, the claim given back
    assert failed == 0 and 300 <= step < job.steps
    assert f"{job.folder}: stopped by SIGTERM, checkpoint at step {step}" in capsys.readouterr().out
    assert not (results / job.folder / "run.json").exists() and not (results / job.folder / run.RUNNING).exists()
    # The same job, run again, goes on from that checkpoint
    assert run.run_local([job], results, tmp_path / "logs", n_jobs=1, threads=1, checkpoint_freq=300, checkpoints=shared) == 0
    record = json.loads((results / job.folder / "run.json").read_text())
    assert record["resumed_at"] == [step]
    assert list(np.load(results / job.folder / "evaluations.npz")["timesteps"]) == [200, 400, 600, 800, 1000, 1200]


def test_the_documented_resume_example_runs_and_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    text = (ROOT / "docs" / "resume.md").read_text()
    block = text.split("<!-- resume-example:begin -->", 1)[1].split("<!-- resume-example:end -->", 1)[0]
    (code,) = re.findall(r"^```python\n(.*?)^```", block, flags=re.MULTILINE | re.DOTALL)
    # The same script with a small budget: 600 steps, a checkpoint every 300, an evaluation every 200
    short = code.replace("TOTAL_STEPS = 20_000", "TOTAL_STEPS = 600").replace("eval_freq=2_000", "eval_freq=200")
    short = short.replace("ResumableCheckpointCallback(5_000,", "ResumableCheckpointCallback(300,")
    short = short.replace('MVRL("MlpMultiViewPolicy", env, seed=1)', 'MVRL("MlpMultiViewPolicy", env, seed=1, **TINY)')
    assert short.count("600") == 1 and "**TINY" in short and "(300," in short and "eval_freq=200" in short
    monkeypatch.chdir(tmp_path)
    th.set_num_threads(1)
    exec(compile(short, "docs/resume.md", "exec"), {"TINY": TINY, "__name__": "__resume__"})
    assert latest_checkpoint("run/checkpoint").step == 600
    # As if the first run had stopped after its checkpoint at step 300: the same script resumes from it
    shutil.rmtree("run/checkpoint/step_600")
    namespace = {"TINY": TINY, "__name__": "__resume__"}
    exec(compile(short, "docs/resume.md", "exec"), namespace)
    assert namespace["model"].num_timesteps == 600
    assert namespace["eval_callback"].evaluations_timesteps == [200, 400, 600]
    assert latest_checkpoint("run/checkpoint").resumed_at() == [300]


def test_a_buffer_saved_before_n_steps_existed_loads_and_samples(tmp_path: Path):
    model = _model(_env())
    model.learn(150)
    buffer = model.replay_buffer
    # As the class pickled it before: no n_steps, no gamma among its attributes
    del buffer.n_steps, buffer.gamma
    assert "n_steps" not in vars(buffer)
    save_to_pkl(tmp_path / "old.pkl", buffer)
    for n_steps in (1, 3):
        loaded = MVRL("MlpMultiViewPolicy", _env(), n_steps=n_steps, **TINY)
        loaded.load_replay_buffer(tmp_path / "old.pkl")
        # The model's settings, as for cluster_sample_ratio
        assert (loaded.replay_buffer.n_steps, loaded.replay_buffer.gamma) == (n_steps, loaded.gamma)
        assert (loaded.replay_buffer.sample(8).last is None) is (n_steps == 1)
