"""
Scale of the future head's targets (next observation, reward) per task: the variance of each dimension, and the
mean squared target, which sets the size of the head's loss when the targets are not standardised, and the same
for the next observation through symlog (``future_symlog``). Also the share
of the history GRU's input pre-activations beyond ±2 (where its sigmoid and tanh gates saturate) at
initialisation, on these observations read raw and through symlog (``history_symlog``).

Steps are taken with uniform random actions (what the replay buffer holds after ``learning_starts``), or with a
trained MVRL model's deterministic actions (``--model``, one path per env).

    python benchmarks/future_target_scale.py --envs HalfCheetah-v5 HalfCheetahNoVel-v5 --steps 5000
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from results_io import append_result, machine

import sb3_mvrl.envs  # noqa: F401 (registers the partially observed tasks)
from sb3_mvrl import MVRL
from sb3_mvrl.mvrl.policies import MultiViewExtractor, symlog


def targets(env_id: str, steps: int, seed: int, model_path: str | None) -> np.ndarray:
    """
    :param env_id: the task
    :param steps: number of steps
    :param seed: seed of the env and of the random actions
    :param model_path: a saved MVRL model to act with (None: uniform random actions)
    :return: (steps, obs_dim + 1), the next observation then the reward of each step
    """
    env = gym.make(env_id)
    env.action_space.seed(seed)
    model = None if model_path is None else MVRL.load(model_path, device="cpu")
    obs, _ = env.reset(seed=seed)
    state, start, rows = None, np.ones(1, dtype=bool), []
    for _ in range(steps):
        if model is None:
            action = env.action_space.sample()
        else:
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        rows.append(np.r_[obs, reward])
        start = np.array([terminated or truncated])
        if terminated or truncated:
            obs, _ = env.reset()
    return np.array(rows)


def gru_saturation(env_id: str, observations: np.ndarray, seed: int, through_symlog: bool) -> float:
    """
    :param env_id: the task (for its spaces)
    :param observations: (steps, obs_dim) observations in the order they came
    :param seed: seed of the GRU's initialisation and of the uniform random actions beside the observations
    :param through_symlog: read the observations through symlog, as ``history_symlog=True`` does
    :return: the share of the GRU's input pre-activations (over every gate and every window chunk) beyond ±2
    """
    env = gym.make(env_id)
    th.manual_seed(seed)
    extractor = MultiViewExtractor(env.observation_space, env.action_space)  # type: ignore[arg-type]
    chunk, action_dim = extractor.history_chunk_size, int(np.prod(env.action_space.shape))
    window = th.as_tensor(observations, dtype=th.float32)
    if through_symlog:
        window = symlog(window)
    actions = 2 * th.rand(len(window), action_dim) - 1
    steps = th.cat([window, actions, th.ones(len(window), 1)], dim=1)
    chunks = steps[: len(steps) // chunk * chunk].reshape(-1, chunk * steps.shape[1])
    gru = extractor.history_gru
    pre_activations = chunks @ gru.weight_ih_l0.T + gru.bias_ih_l0
    return float((pre_activations.abs() > 2).float().mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5", "HalfCheetahNoVel-v5"])
    parser.add_argument("--models", nargs="*", default=[], help="one saved MVRL model per env (default: random actions)")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results" / "future_target_scale.jsonl")
    args = parser.parse_args()
    if args.models and len(args.models) != len(args.envs):
        parser.error(f"--models takes one path per env: {len(args.envs)} envs, {len(args.models)} models.")
    for i, env_id in enumerate(args.envs):
        model_path = args.models[i] if args.models else None
        rows = targets(env_id, args.steps, args.seed, model_path)
        variance = rows.var(axis=0)
        result = {
            "env": env_id,
            "policy": model_path or "random",
            "steps": args.steps,
            "seed": args.seed,
            "observation_variance": [round(float(v), 4) for v in variance[:-1]],
            "reward_variance": round(float(variance[-1]), 4),
            "mean_squared_observation": round(float(np.square(rows[:, :-1]).mean()), 4),
            "mean_squared_observation_symlog": round(float(symlog(th.as_tensor(rows[:, :-1])).square().mean()), 4),
            "mean_squared_reward": round(float(np.square(rows[:, -1]).mean()), 4),
            "gru_saturated_raw": round(gru_saturation(env_id, rows[:, :-1], args.seed, through_symlog=False), 4),
            "gru_saturated_symlog": round(gru_saturation(env_id, rows[:, :-1], args.seed, through_symlog=True), 4),
            "machine": machine(),
        }
        print(
            f"{env_id} ({result['policy']}): observation variance {variance[:-1].min():.3g} to {variance[:-1].max():.3g}, "
            f"mean squared observation {result['mean_squared_observation']:.3g} "
            f"({result['mean_squared_observation_symlog']:.3g} through symlog), "
            f"mean squared reward {result['mean_squared_reward']:.3g}, reward variance {variance[-1]:.3g}, "
            f"GRU input pre-activations beyond ±2: {result['gru_saturated_raw']:.1%} raw, "
            f"{result['gru_saturated_symlog']:.1%} through symlog"
        )
        append_result(args.results, result)


if __name__ == "__main__":
    main()
