"""
Does a trained model's representation hold the state that its observation leaves out? A linear probe (ridge
regression) from the actor's features to the fully observed original's observation, on the states that the model's
own policy visits, beside two probes that need no learning: from the partial observation alone, and from the last two
observations (whose difference is a finite-difference velocity).

Episodes are run with the model's deterministic action plus Gaussian noise (``--noise``, the exploration noise of
training by default), so that the probe sees some spread around the policy's own states. The probe is fitted on all
episodes but the last and scored on the last (R^2 per dimension; the mean over the dimensions that the task removes,
and over all). A model whose features probe well but that acts far below the oracle has the state and does not use it
well; one whose features probe badly does not recover the state.

    python benchmarks/state_probe.py --model run/HalfCheetahNoVel-v5.zip --env HalfCheetahNoVel-v5 --algo mvrl
    python benchmarks/state_probe.py --model run/checkpoint/step_500000/model.zip --env HalfCheetahNoVel-v5 --record
    python benchmarks/state_probe.py --model LOGS/long/mvrl/HalfCheetahNoVel-v5_1/mvrl/HalfCheetahNoVel-v5_1/\
HalfCheetahNoVel-v5.zip --env HalfCheetahNoVel-v5 --record --run long/mvrl/HalfCheetahNoVel-v5_1

Models trained with VecNormalize are refused: the probe reads raw observations.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from results_io import add_model_arguments, append_result, load_model, model_record

import sb3_mvrl  # noqa: F401  (registers the partially observed task ids)
from sb3_mvrl import MVRL, MVSAC
from sb3_mvrl.common.policies import MultiViewBasePolicy
from sb3_mvrl.envs.wrappers import ZeroDimensions, _DropDimensions

RESULTS = Path(__file__).resolve().parent / "results" / "state_probe.jsonl"
ALGOS = {"mvrl": MVRL, "mvsac": MVSAC}


def removed_dimensions(env: gym.Env) -> tuple[int, ...]:
    """
    :param env: a task of the suite, wrapped
    :return: the dimensions of the original observation that its wrappers remove or zero at every step (empty: none,
        as for the flickering and noisy tasks, whose every dimension is then the probe's target)
    """
    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        # RemoveVelocity and RemovePosition drop their dimensions, ZeroDimensions zeroes them: both name them
        if isinstance(layer, (_DropDimensions, ZeroDimensions)):
            return tuple(layer.indices)
        # The RL Zoo's MaskVelocityWrapper (its PendulumNoVel-v1 replaces ours once rl_zoo3 is imported) multiplies by
        # a mask of zeros and ones
        mask = getattr(layer, "mask", None)
        if type(layer).__name__ == "MaskVelocityWrapper" and isinstance(mask, np.ndarray):
            return tuple(int(index) for index in np.flatnonzero(mask == 0))
        layer = layer.env
    return ()


def collect(policy: MultiViewBasePolicy, env_id: str, episodes: int, noise: float, seed: int) -> list[dict[str, np.ndarray]]:
    """
    :param policy: the model's policy
    :param env_id: the task
    :param episodes: episodes to run
    :param noise: standard deviation of the Gaussian noise added to the deterministic action (in [-1, 1] units)
    :param seed: the first episode's reset seed (then seed + 1, ...) and the noise's seed
    :return: per episode, the actor's features, the observations, the previous observations and the original's
        observations, one row per step
    """
    rng = np.random.default_rng(seed)
    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    data = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        state = policy.initial_state(1)
        previous = observation.copy()
        rows: dict[str, list[np.ndarray]] = {"features": [], "observation": [], "previous": [], "state": []}
        done, start = False, True
        while not done:
            with th.inference_mode():
                tensors = [th.as_tensor(array) for array in state]
                features = policy.actor_features(th.as_tensor(observation[None]).float(), *tensors)
            rows["features"].append(features[0].numpy().copy())
            rows["observation"].append(observation.copy())
            rows["previous"].append(previous)
            rows["state"].append(env.unwrapped._get_obs().copy())  # type: ignore[attr-defined]
            action, state = policy.predict(observation[None], state=state, episode_start=np.array([start]), deterministic=True)
            start = False
            scaled = np.clip(policy.scale_action(action[0]) + noise * rng.standard_normal(action.shape[1]), -1, 1)
            previous = observation.copy()
            observation, _, terminated, truncated, _ = env.step(policy.unscale_action(scaled).clip(low, high))
            done = terminated or truncated
        data.append({name: np.array(values) for name, values in rows.items()})
    env.close()
    return data


def ridge_r2(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, test_y: np.ndarray, alpha: float) -> np.ndarray:
    """
    :param train_x: (n, d) inputs to fit on
    :param train_y: (n, k) targets to fit
    :param test_x: (m, d) inputs to score on
    :param test_y: (m, k) targets to score
    :param alpha: the ridge penalty, on standardised inputs, per training row
    :return: (k,) the test R^2 of each target (NaN for a target constant on the test rows, which has none)
    """
    mean, std = train_x.mean(axis=0), train_x.std(axis=0) + 1e-8
    fit_x = np.hstack([(train_x - mean) / std, np.ones((len(train_x), 1))])
    score_x = np.hstack([(test_x - mean) / std, np.ones((len(test_x), 1))])
    penalty = alpha * len(train_x) * np.eye(fit_x.shape[1])
    penalty[-1, -1] = 0.0
    weights = np.linalg.solve(fit_x.T @ fit_x + penalty, fit_x.T @ train_y)
    residual = ((score_x @ weights - test_y) ** 2).sum(axis=0)
    total = ((test_y - test_y.mean(axis=0)) ** 2).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(total > 1e-12, 1.0 - residual / np.maximum(total, 1e-300), np.nan)


def probe(data: list[dict[str, np.ndarray]], alpha: float) -> dict[str, np.ndarray]:
    """
    :param data: episodes from :func:`collect`, at least two
    :param alpha: the ridge penalty
    :return: per input (``features``, ``observation``, ``two_observations``), the test R^2 of each original dimension
    """
    train = {name: np.concatenate([episode[name] for episode in data[:-1]]) for name in data[0]}
    test = data[-1]
    inputs = {
        "features": lambda part: part["features"],
        "observation": lambda part: part["observation"],
        "two_observations": lambda part: np.hstack([part["observation"], part["previous"]]),
    }
    return {name: ridge_r2(read(train), train["state"], read(test), test["state"], alpha) for name, read in inputs.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_model_arguments(parser, list(ALGOS), RESULTS)
    parser.add_argument("--episodes", type=int, default=4, help="episodes: all but the last fit the probe")
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=1000, help="reset seeds from here (not the training seeds)")
    parser.add_argument("--alpha", type=float, default=1e-3)
    args = parser.parse_args()
    if args.episodes < 2:
        parser.error("--episodes must be at least 2: one to score the probe on, the others to fit it")
    model = load_model(parser, args, ALGOS)
    data = collect(model.policy, args.env, args.episodes, args.noise, args.seed)
    r2 = probe(data, args.alpha)
    removed = removed_dimensions(gym.make(args.env))
    target = list(removed) or list(range(data[0]["state"].shape[1]))
    summary = {name: {"removed": float(values[target].mean()), "all": float(values.mean())} for name, values in r2.items()}
    for name, values in summary.items():
        print(f"{name:>17}: R^2 {values['removed']:.3f} on the removed dimensions, {values['all']:.3f} on all")
    if args.record:
        record = model_record(
            args,
            model.num_timesteps,
            episodes=args.episodes,
            steps=int(sum(len(episode["state"]) for episode in data)),
            noise=args.noise,
            seed=args.seed,
            alpha=args.alpha,
            removed=target if removed else [],
            r2=summary,
            r2_per_dimension={name: np.round(values, 4).tolist() for name, values in r2.items()},
        )
        append_result(RESULTS, record)
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
