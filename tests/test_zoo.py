"""RL Zoo integration: the scripts as a user runs them, the hyperparameter files and the Optuna sampler."""

import argparse
import importlib.util
import inspect
import os
import subprocess
import sys
import types
import warnings
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from conftest import assert_zoo_entry_reached
from stable_baselines3 import TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mvrl import MVRL
from sb3_mvrl.envs import BASE_ENV_IDS, POMDP_ENV_IDS
from sb3_mvrl.mvrl.policies import VIEWS

ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS = ROOT / "hyperparams"
FILES = ("mvrl", "td3", "sac", "td3_history")
SUITE = {*POMDP_ENV_IDS, *BASE_ENV_IDS, "PendulumNoVel-v1"}
# A task registered by sb3_mvrl, with 50-step episodes so that evaluations are short
ENV_ID = "PendulumNoPos-v1"
TINY = ["--env-kwargs", "max_episode_steps:50", "--num-threads", "1", "-n", "150", "--eval-freq", "50", "--eval-episodes", "2"]
TINY_PARAMS = ["learning_starts:100", "buffer_size:1000", "batch_size:32"]
# The RL Zoo's `normalize` setting, VecNormalize on the observations only (docs/design.md measured it)
NORM_OBS = "{'norm_obs': True, 'norm_reward': False}"
POLICY_KWARGS = {
    "mvrl": ["history_length:4", "policy_kwargs:dict(net_arch=[32, 32], history_hidden_size=16)"],
    "td3_history": ["policy_kwargs:dict(net_arch=[32, 32])"],
}


@pytest.fixture(scope="module", autouse=True)
def _rl_zoo_imported_here() -> Iterator[None]:
    """
    The RL Zoo (imported by sb3_mvrl.zoo) is imported inside this module's tests only, and gymnasium's
    TimeLimit, which it replaces on import (rl_zoo3.gym_patches), is put back afterwards for other modules.
    """
    modules = [gym.wrappers, gym.envs.registration, getattr(gym.wrappers, "common", None)]
    saved = [(module, module.TimeLimit) for module in modules if module is not None and hasattr(module, "TimeLimit")]
    yield
    for module, time_limit in saved:
        module.TimeLimit = time_limit


# Seconds a subprocess may take: each takes seconds alone, but a CI machine may be busy
TIMEOUT = 900


def outputs_of(processes: list[subprocess.Popen]) -> list[str]:
    """Wait for each process and return its output; on any failure none is left running."""
    try:
        return [process.communicate(timeout=TIMEOUT)[0] for process in processes]
    finally:
        for process in processes:
            process.kill()


def run(*args: str, timeout: float = TIMEOUT) -> str:
    """Run ``python ARGS`` from the repository root, as a user would, and return its output."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    result = subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"python {' '.join(args)} failed:\n{output[-4000:]}"
    return output


def train_command(entry: list[str], algo: str, seed: int, log_folder: Path) -> list[str]:
    return [
        *entry,
        *("--algo", algo, "--env", ENV_ID, "--seed", str(seed), "-f", str(log_folder), *TINY),
        *("-params", *TINY_PARAMS, *POLICY_KWARGS[algo]),
    ]


@pytest.fixture(scope="module")
def zoo_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two runs of mvrl (``python train.py``) and two of td3_history (``python -m sb3_mvrl.zoo train``)."""
    log_folder = tmp_path_factory.mktemp("logs")
    entries = {"mvrl": ["train.py"], "td3_history": ["-m", "sb3_mvrl.zoo", "train"]}
    for seed in (1, 2):
        # One process per algorithm at a time: runs of the same algorithm would race for the run id
        processes = {
            algo: subprocess.Popen(
                [sys.executable, *train_command(entry, algo, seed, log_folder)],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for algo, entry in entries.items()
        }
        for (algo, process), output in zip(processes.items(), outputs_of(list(processes.values())), strict=True):
            assert process.returncode == 0, f"training {algo} failed:\n{output[-4000:]}"
            assert f"Loading hyperparameters from: {HYPERPARAMS / f'{algo}.yml'}" in output
    return log_folder


def test_train_writes_loadable_models(zoo_logs: Path):
    for run_id in (1, 2):
        run_folder = zoo_logs / "mvrl" / f"{ENV_ID}_{run_id}"
        model = MVRL.load(run_folder / f"{ENV_ID}.zip")
        assert model.history_length == 4 and model.policy_kwargs["history_hidden_size"] == 16
        assert (run_folder / "evaluations.npz").is_file()
        with open(run_folder / ENV_ID / "args.yml") as file:
            args = dict(yaml.load(file, Loader=yaml.UnsafeLoader))
        # The default hyperparameter file is recorded as if it had been passed
        assert args["conf_file"] == str(HYPERPARAMS / "mvrl.yml")

    baseline = TD3.load(zoo_logs / "td3_history" / f"{ENV_ID}_1" / f"{ENV_ID}.zip")
    # PendulumNoPos-v1 observes the angular velocity only: 15 observations and 15 actions
    assert baseline.observation_space.shape == (30,)


# rl_zoo3.enjoy imports requests, which rl-zoo3 does not declare as a dependency
@pytest.mark.skipif(importlib.util.find_spec("requests") is None, reason="rl_zoo3.enjoy needs requests")
def test_enjoy_runs_trained_agent(zoo_logs: Path):
    output = run(
        "enjoy.py", "--algo", "mvrl", "--env", ENV_ID, "-f", str(zoo_logs), "--exp-id", "1", "-n", "120", "--no-render"
    )
    # The 50-step episodes of training (env_kwargs in args.yml) are used again
    assert "2 Episodes" in output and "Mean episode length: 50.00" in output


@pytest.mark.skipif(importlib.util.find_spec("requests") is None, reason="rl_zoo3.enjoy needs requests")
def test_enjoy_uses_the_saved_observation_statistics(tmp_path: Path):
    # `normalize` in the hyperparameters: the observation statistics are saved with the model and read back
    log_folder = tmp_path / "logs"
    command = train_command(["train.py"], "mvrl", 3, log_folder)
    run(*command, f"normalize:{NORM_OBS}")
    run_folder = log_folder / "mvrl" / f"{ENV_ID}_1"
    statistics = VecNormalize.load(str(run_folder / ENV_ID / "vecnormalize.pkl"), make_vec_env(ENV_ID))
    statistics.close()
    # The first reset's observation and those of 150 steps of one env; the reward is left alone
    assert statistics.obs_rms.count == pytest.approx(151) and not statistics.norm_reward
    output = run(
        "enjoy.py", "--algo", "mvrl", "--env", ENV_ID, "-f", str(log_folder), "--exp-id", "1", "-n", "60", "--no-render"
    )
    assert "Loading running average" in output and "1 Episodes" in output


def test_enjoy_loads_without_replay_buffer(zoo_logs: Path):
    from rl_zoo3.utils import ALGOS

    from sb3_mvrl.zoo import loading_for_inference

    path = zoo_logs / "mvrl" / f"{ENV_ID}_1" / f"{ENV_ID}.zip"
    with loading_for_inference():
        model = ALGOS["mvrl"].load(path)
        assert ALGOS["mvrl"].__name__ == "MVRL"
    assert model.replay_buffer.buffer_size == 1
    assert ALGOS["mvrl"] is MVRL and ALGOS["td3_history"] is TD3


@pytest.mark.skipif(importlib.util.find_spec("seaborn") is None, reason="needs rl_zoo3[plots]")
def test_plots(zoo_logs: Path, tmp_path: Path):
    results = tmp_path / "results"
    output = run(
        *("-m", "sb3_mvrl.zoo", "plot", "all_plots", "-a", "mvrl", "td3_history", "-e", ENV_ID),
        *("-f", str(zoo_logs), "-o", str(results), "--no-display"),
    )
    assert f"|{ENV_ID}|" in output.replace(" ", "")
    figures = tmp_path / "figures"
    rliable = ["--rliable", "--versus", "--iqm"] if importlib.util.find_spec("rliable") else []
    run("-m", "sb3_mvrl.zoo", "plot_from_file", "-i", f"{results}.pkl", *rliable, "--save-figures", str(figures))
    saved = sorted(path.name for path in figures.iterdir())
    assert saved[0] == f"01_Results_{ENV_ID}.png" and saved[-1].endswith("Sensitivity_plot.png")
    if rliable:
        assert any("Rliable_metrics" in name for name in saved) and any("Probability_of_Improvement" in name for name in saved)

    run(
        *("-m", "sb3_mvrl.zoo", "plot", "plot_train", "-a", "mvrl", "-e", ENV_ID, "-f", str(zoo_logs), "-w", "2"),
        "--save-figures",
        str(tmp_path),
    )
    assert (tmp_path / "01_Training_Episodic_Reward.png").is_file()


def test_optimize_workers_share_journal_study(tmp_path: Path):
    storage = tmp_path / "optuna" / "study.log"
    n_trials = 2
    command = [
        *("train.py", "--algo", "mvrl", "--env", "Pendulum-v1", "-optimize", "--storage", str(storage)),
        *("--study-name", "shared", "--n-trials", str(n_trials), "--sampler", "random", "--pruner", "none"),
        *("-n", "150", "--n-evaluations", "1", "--eval-episodes", "1", "--env-kwargs", "max_episode_steps:50"),
        *("--num-threads", "1", "--no-optim-plots", "-f", str(tmp_path / "logs"), "-params", "learning_starts:140"),
    ]
    workers = [
        subprocess.Popen(
            [sys.executable, *command, "--seed", str(seed)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for seed in (1, 2)
    ]
    for worker, output in zip(workers, outputs_of(workers), strict=True):
        assert worker.returncode == 0, output[-4000:]

    study = optuna.load_study(
        study_name="shared",
        storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage))),
    )
    assert len(study.trials) == 2 * n_trials
    assert all(trial.state == optuna.trial.TrialState.COMPLETE for trial in study.trials)
    # Each trial records the process that ran it
    pids = sorted(int(trial.user_attrs["worker"].rsplit(":", 1)[1]) for trial in study.trials)
    assert pids == sorted(worker.pid for worker in workers for _ in range(n_trials))


def test_sampler_builds_mvrl():
    from rl_zoo3 import hyperparams_opt

    from sb3_mvrl.common.deprecation import DEPRECATED_OPTIONS
    from sb3_mvrl.zoo import convert_mvrl_params, sample_mvrl_params

    assert hyperparams_opt.HYPERPARAMS_SAMPLER["mvrl"] is sample_mvrl_params
    assert hyperparams_opt.HYPERPARAMS_CONVERTER["mvrl"] is convert_mvrl_params
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    future_heads, clustering, unit_scales = [], [], []
    for _ in range(20):
        trial = study.ask()
        params = sample_mvrl_params(trial, 1, 1, {})
        # --trial-id converts the stored params back into the same keyword arguments
        assert convert_mvrl_params(trial.params) == params
        # Only supported options are searched: a deprecated one would warn here
        assert not set(DEPRECATED_OPTIONS) & {*params, *params["policy_kwargs"]}
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", buffer_size=10, **params)
        assert model.history_length == params["history_length"] and model.gamma == pytest.approx(trial.user_attrs["gamma"])
        assert model.history_learning_rate == params["history_learning_rate"] == trial.params["history_learning_rate"]
        assert model.policy.history_unit_scale == trial.params["history_unit_scale"] and not model.policy.history_symlog
        assert (model.policy.history_scale is not None) == model.policy.history_unit_scale
        unit_scales.append(trial.params["history_unit_scale"])
        future_heads.append(trial.params["future_head"])
        if trial.params["future_head"]:
            assert model.policy.views == ("history", "present", "future")
            assert model.future_coef == trial.params["future_coef"]
        else:
            # The head's weight is not sampled for a policy without it
            assert model.policy.views == ("history", "present") and "future_coef" not in trial.params
        clustering.append(trial.params["clustering"])
        if trial.params["clustering"]:
            assert model.cluster_sample_ratio == trial.params["cluster_sample_ratio"]
            assert 0.05 <= model.cluster_sample_ratio <= 0.5
        else:
            # Off, as by default: no ratio sampled
            assert model.cluster_sample_ratio == 0.0 and "cluster_sample_ratio" not in trial.params
    assert set(future_heads) == set(clustering) == set(unit_scales) == {False, True}


SHARED = {"history_length": 5, "learning_rate": 1e-3, "batch_size_pow": 6, "tau": 0.02, "one_minus_gamma": 0.01}
SHARED.update(net_arch="small", history_hidden_size=32, history_chunk_size=5, clustering=False)


@pytest.mark.parametrize(
    "stored, policy_kwargs",
    [
        # The categoricals of trials stored before the deprecated choices left the search space
        (
            {"history_input": "symlog", "future_head": True, "future_coef": 0.5, "future_action": True}
            | {"future_features": False, "future_trains_present": False, "future_targets": "standardised"},
            {"history_symlog": True, "history_unit_scale": False, "future_action": True, "future_features": False}
            | {"future_trains_present": False, "normalize_future": True, "future_symlog": False, "views": VIEWS},
        ),
        (
            {"history_input": "unit_scale", "future_head": True, "future_coef": 0.5, "future_targets": "symlog"},
            {"history_symlog": False, "history_unit_scale": True, "normalize_future": False, "future_symlog": True}
            | {"views": VIEWS},
        ),
        # The bools stored before those categoricals
        (
            {"history_symlog": True, "future_head": True, "future_coef": 0.5, "normalize_future": True},
            {"history_symlog": True, "history_unit_scale": False, "normalize_future": True, "future_symlog": False}
            | {"views": VIEWS},
        ),
        # Stored before the GRU's input was sampled at all: it ran raw, whatever the default is now
        ({"future_head": False}, {"history_symlog": False, "history_unit_scale": False, "views": VIEWS[:2]}),
    ],
)
def test_stored_trials_of_earlier_search_spaces_still_convert(stored, policy_kwargs):
    from sb3_mvrl.zoo import convert_mvrl_params

    hyperparams = convert_mvrl_params({**SHARED, **stored})
    expected = {"net_arch": [64, 64], "history_hidden_size": 32, "history_chunk_size": 5, **policy_kwargs}
    assert hyperparams["policy_kwargs"] == expected
    # A deprecated option still builds the model it did, with its warning
    deprecated = any(hyperparams["policy_kwargs"].get(name) for name in ("history_symlog", "future_action", "future_symlog"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", buffer_size=10, **hyperparams)
    assert any(issubclass(w.category, DeprecationWarning) for w in caught) == deprecated
    assert model.policy.history_unit_scale == policy_kwargs["history_unit_scale"]


def test_register_is_idempotent():
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS

    from sb3_mvrl.zoo import register

    patched_init = ExperimentManager.__init__
    register()
    register()
    assert ExperimentManager.__init__ is patched_init
    assert not hasattr(patched_init.__wrapped__, "_sb3_mvrl_patched")
    assert ALGOS["mvrl"] is MVRL and hyperparams_opt.HYPERPARAMS_SAMPLER["td3_history"] is hyperparams_opt.sample_td3_params


def test_default_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    from sb3_mvrl.zoo import HYPERPARAMS_ENV_VAR, default_config, hyperparams_folder

    assert hyperparams_folder() == HYPERPARAMS
    assert default_config("mvrl", "HalfCheetahNoVel-v5") == HYPERPARAMS / "mvrl.yml"
    assert default_config("td3", "HopperFlicker-v5") == HYPERPARAMS / "td3.yml"
    # Only ours know mvrl; for other tasks, td3 and sac keep the RL Zoo's tuned files
    assert default_config("mvrl", "LunarLanderContinuous-v3") == HYPERPARAMS / "mvrl.yml"
    assert default_config("td3", "LunarLanderContinuous-v3") is None
    assert default_config("ppo", "CartPole-v1") is None

    monkeypatch.setenv(HYPERPARAMS_ENV_VAR, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=HYPERPARAMS_ENV_VAR):
        default_config("mvrl", ENV_ID)
    with pytest.warns(UserWarning, match="RL Zoo's"):
        assert default_config("td3", ENV_ID) is None
    (tmp_path / "mvrl.yml").write_text("default: {}\n")
    assert default_config("mvrl", ENV_ID) == (tmp_path / "mvrl.yml").resolve()


def test_default_config_reaches_wandb(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    from rl_zoo3.exp_manager import ExperimentManager

    import sb3_mvrl.zoo  # noqa: F401  (our files become the default)

    # rl_zoo3.train with --track gives wandb.init a copy of the arguments, conf_file None, before the manager exists
    class Config(dict):
        def update(self, values: dict, allow_val_change: bool = False) -> None:
            assert allow_val_change
            super().update(values)

    wandb = types.ModuleType("wandb")
    wandb.run = types.SimpleNamespace(config=Config(conf_file=None))  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "wandb", wandb)
    for track, recorded in ((False, None), (True, str(HYPERPARAMS / "mvrl.yml"))):
        args = argparse.Namespace(conf_file=None, track=track)
        ExperimentManager(args, "mvrl", ENV_ID, str(tmp_path), n_timesteps=1, eval_freq=-1, verbose=0)
        assert args.conf_file == str(HYPERPARAMS / "mvrl.yml")
        assert wandb.run.config == {"conf_file": recorded}


def test_cli_usage(capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch):
    # main() hands the options to the RL Zoo's scripts through sys.argv
    monkeypatch.setattr(sys, "argv", ["zoo"])
    import sb3_mvrl.zoo

    with pytest.raises(SystemExit) as exit_info:
        sb3_mvrl.zoo.main([])
    assert exit_info.value.code == 2 and "record_video" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown command 'plots'"):
        sb3_mvrl.zoo.main(["plots"])
    with pytest.raises(SystemExit, match="unknown plot"):
        sb3_mvrl.zoo.main(["plot", "bars"])


def load(name: str) -> dict:
    with open(HYPERPARAMS / f"{name}.yml") as file:
        return yaml.safe_load(file)


@pytest.mark.parametrize("name", FILES)
def test_files_cover_the_suite(name: str):
    assert set(load(name)) - {"default"} == SUITE


def test_mvrl_budget_matches_td3():
    mvrl, td3, history = load("mvrl"), load("td3"), load("td3_history")
    for env_id in SUITE:
        assert mvrl[env_id]["n_timesteps"] == td3[env_id]["n_timesteps"] == history[env_id]["n_timesteps"]
        assert mvrl[env_id]["learning_starts"] == td3[env_id]["learning_starts"] == 10_000
        assert history[env_id]["env_wrapper"] == [{"rl_zoo3.wrappers.HistoryWrapper": {"horizon": 15}}]
        if env_id != "PendulumNoVel-v1":
            assert td3[env_id]["policy_kwargs"] == "dict(net_arch=[400, 300])"
            # The same MLP; HalfCheetah-v5's history GRU keeps the running unit scale, where the default missed 90% of
            # TD3 on the tuning seeds (docs/design.md); every other task reads it at the default
            per_task = env_id == "HalfCheetah-v5"
            running = ", history_unit_scale=True, history_scale_bound=1.0, history_scale_fixed=False"
            assert mvrl[env_id]["policy_kwargs"] == f"dict(net_arch=[400, 300]{running if per_task else ''})"
            assert (mvrl[env_id]["noise_type"], mvrl[env_id]["noise_std"]) == (
                td3[env_id]["noise_type"],
                td3[env_id]["noise_std"],
            )
    assert td3["HalfCheetahNoVel-v5"]["learning_rate"] == 1e-3 and "learning_rate" not in mvrl["HalfCheetahNoVel-v5"]
    assert td3["PendulumNoVel-v1"]["n_timesteps"] == 30_000 and td3["Pendulum-v1"]["gamma"] == 0.98
    assert mvrl["PendulumNoVel-v1"] == {
        "n_timesteps": 30_000,
        "policy": "MlpMultiViewPolicy",
        "gamma": 0.98,
        "buffer_size": 200_000,
        "learning_starts": 10_000,
        "cluster_freq": 3_000,
    }


@pytest.mark.parametrize("env_id", sorted([*SUITE, "default"]))
def test_mvrl_entries_schedule_clusters_within_their_budget(env_id: str):
    entry = load("mvrl")[env_id]
    cluster_freq = entry.get("cluster_freq", inspect.signature(MVRL).parameters["cluster_freq"].default)
    # Clustering turned on (--hyperparams cluster_sample_ratio:0.15) clusters at least 5 times in the file's budget
    # (the rule is n_timesteps / 10)
    assert entry["n_timesteps"] // cluster_freq >= 5


# Every entry, plus each file's "default" on a task that the file does not list
ENTRIES = [(name, env_id) for name in FILES for env_id in sorted(SUITE)] + [
    (name, "MountainCarContinuous-v0") for name in FILES if "default" in load(name)
]


@pytest.mark.parametrize(("algo", "env_id"), ENTRIES, ids=[f"{algo}-{env_id}" for algo, env_id in ENTRIES])
def test_entry_builds(algo: str, env_id: str, tmp_path: Path):
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS

    import sb3_mvrl.zoo  # noqa: F401  (our files become the default)

    # The experiment manager of `train.py`, without --conf-file (our files are the default) and with a small buffer
    manager = ExperimentManager(
        argparse.Namespace(),
        algo,
        env_id,
        str(tmp_path),
        n_timesteps=1,
        eval_freq=-1,
        hyperparams={"buffer_size": 10},
        verbose=0,
    )
    assert manager.config == str(HYPERPARAMS / f"{algo}.yml")
    model, _ = manager.setup_experiment()
    assert isinstance(model, ALGOS[algo])
    # The entry of the task (or the file's default) is what the model was built with
    entries = load(algo)
    assert_zoo_entry_reached(model, entries.get(env_id, entries.get("default")))
    model.learn(1)
    observation = model.get_env().reset()
    action, _ = model.predict(observation, episode_start=np.ones(1, dtype=bool), deterministic=True)
    assert action.shape == (1, *model.action_space.shape)
    model.get_env().close()


def test_train_continues_with_the_replay_buffer_and_its_windows(tmp_path: Path):
    from stable_baselines3.common.save_util import load_from_pkl

    log_folder = tmp_path / "logs"
    run(*train_command(["train.py"], "mvrl", 1, log_folder), "--save-replay-buffer")
    first = log_folder / "mvrl" / f"{ENV_ID}_1"
    output = run(
        *train_command(["train.py"], "mvrl", 2, log_folder), "-i", str(first / f"{ENV_ID}.zip"), "--save-replay-buffer"
    )
    assert "Loading pretrained agent" in output and "Loading replay buffer" in output
    before = load_from_pkl(first / "replay_buffer.pkl")
    after = load_from_pkl(log_folder / "mvrl" / f"{ENV_ID}_2" / "replay_buffer.pkl")
    # The first run's 150 transitions, then the continuation's 150
    assert (before.pos, after.pos, after.history_length) == (150, 300, 4)
    for name in ("observations", "next_observations", "actions", "rewards", "episode_steps"):
        np.testing.assert_array_equal(getattr(after, name)[:150], getattr(before, name)[:150])
    # Each window holds exactly the earlier steps of its episode: a step k back belongs iff every stored next
    # observation in between is the following stored observation (a reset never continues the terminal one)
    samples = after.get_samples(np.arange(300), np.zeros(300, dtype=int))
    linked = np.r_[False, np.all(after.next_observations[:299, 0] == after.observations[1:300, 0], axis=1)]
    expected = np.zeros((300, 4), dtype=np.float32)
    for t in range(300):
        back = 0
        while back < 4 and t - back > 0 and linked[t - back]:
            back += 1
        expected[t, 4 - back :] = 1.0
    np.testing.assert_array_equal(samples.history_mask.numpy(), expected)
    # The continuation reset the envs: its first transition starts an episode, with an empty window
    assert after.episode_steps[150, 0] == 0 and expected[150].sum() == 0 and expected[151].sum() == 1
    window = samples.history_observations.numpy()
    for t in range(1, 300):
        for k in range(1, int(expected[t].sum()) + 1):
            np.testing.assert_array_equal(window[t, 4 - k], after.observations[t - k, 0])


def test_the_seed_of_a_checkpoint_is_added_to_a_command_that_gives_none_or_a_negative_one(tmp_path: Path):
    # Imported here, as the RL Zoo is in this file: importing rl_zoo3 patches gymnasium for the tests after it
    from sb3_mvrl.common.checkpoints import ResumableCheckpointCallback, latest_checkpoint
    from sb3_mvrl.zoo.resume import seed_arguments

    assert seed_arguments(["--algo", "mvrl"], None) == ["--algo", "mvrl"]
    model = MVRL("MlpMultiViewPolicy", "Pendulum-v1", learning_starts=50, buffer_size=200, policy_kwargs={"net_arch": [16]})
    model.learn(100, callback=ResumableCheckpointCallback(100, tmp_path, settings={"seed": 7}))
    checkpoint = latest_checkpoint(tmp_path)
    assert seed_arguments(["--algo", "mvrl"], checkpoint) == ["--algo", "mvrl", "--seed", "7"]
    # A seed given in any form argparse reads as --seed is the command's own (a different one is then refused)
    for given in (["--seed", "3"], ["--seed=3"], ["--se", "3"], ["--see=3"], ["--seed", "0"], ["--seed", "--progress"]):
        assert seed_arguments(given, checkpoint) == given
    # A negative one asks the RL Zoo for a random seed, which the resume would refuse: the checkpoint's replaces it
    for given in (["--seed", "-1", "--algo", "mvrl"], ["--algo", "mvrl", "--seed=-1"], ["--se", "-5", "--algo", "mvrl"]):
        assert sorted(seed_arguments(given, checkpoint)) == sorted(["--algo", "mvrl", "--seed", "7"]), given


def test_the_benchmark_runner_reads_the_hyperparameter_folder_that_train_py_reads(tmp_path: Path, monkeypatch):
    # benchmarks/run.py cannot import sb3_mvrl.zoo (it imports the RL Zoo): its copy of the lookup must agree
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import run

    from sb3_mvrl.zoo import HYPERPARAMS_ENV_VAR, hyperparams_folder

    assert run.HYPERPARAMS_ENV_VAR == HYPERPARAMS_ENV_VAR
    assert run.hyperparams_folder().resolve() == hyperparams_folder()
    (tmp_path / "mvrl.yml").write_text("default: {}\n")
    monkeypatch.setenv(HYPERPARAMS_ENV_VAR, str(tmp_path))
    assert run.hyperparams_folder().resolve() == hyperparams_folder() == tmp_path.resolve()
