"""
Does a trained model use what it knows? Actor saturation and critic calibration on the model's own deterministic
episodes, for MVRL and MVSAC and for SB3's TD3 and SAC (the oracle), so that a run far below the oracle can be told
apart from it:

- saturation: the share of action components at the bounds (``|a| > 0.99``) and the size of the actor's output
  before its tanh. A component whose pre-tanh value is above 3 passes less than 1% of the critic's gradient on to the
  actor, so the actor can hardly move it;
- pinned: the share of all action components that are past that point while the critic's gradient points back
  inside (``dQ/da * sign(a) < 0``): the critic asks for less, and the actor cannot follow;
- calibration: the critic's Q1 beside the discounted return that followed, on the steps whose discounted tail lies
  in the episode (a truncated episode's last ``--horizon`` steps are left out).

    python benchmarks/policy_check.py --model run/HalfCheetahNoVel-v5.zip --env HalfCheetahNoVel-v5 --algo mvrl
    python benchmarks/policy_check.py --model LOGS/long/oracle/Hopper-v5_1/td3/Hopper-v5_1/Hopper-v5.zip --env Hopper-v5 \
--algo td3 --record --run long/oracle/Hopper-v5_1

Models trained with VecNormalize are refused: the check feeds raw observations.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from results_io import add_model_arguments, append_result, load_model, model_record
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

import sb3_mvrl  # noqa: F401  (registers the partially observed task ids)
from sb3_mvrl import MVRL, MVSAC
from sb3_mvrl.common.policies import MultiViewBasePolicy

RESULTS = Path(__file__).resolve().parent / "results" / "policy_check.jsonl"
ALGOS: dict[str, type[OffPolicyAlgorithm]] = {"mvrl": MVRL, "mvsac": MVSAC, "td3": TD3, "sac": SAC}
# Beyond this pre-tanh size the tanh passes under 1% of the gradient (1 - tanh(3)^2 = 0.0099)
PINNED_PRE_TANH = 3.0
SATURATED = 0.99


def actor_and_critic(model: OffPolicyAlgorithm, observation: np.ndarray, state: Any) -> tuple[th.Tensor, float, th.Tensor]:
    """
    :param model: the model
    :param observation: (obs_dim,) the current observation
    :param state: the history windows that end at the previous step (MVRL, MVSAC), or None
    :return: the deterministic action before its tanh (action_dim,), the critic's Q1 at its tanh, and dQ1/da there
        (action_dim,)
    """
    policy = model.policy
    obs = th.as_tensor(observation[None]).float()
    with th.no_grad():
        if isinstance(policy, MultiViewBasePolicy):
            inputs = (obs, *(th.as_tensor(array) for array in state))
            features = policy.actor_features(*inputs)
            critic_features = policy.critic.features_extractor(*inputs)
            if isinstance(model, MVSAC):
                pre_tanh = policy.actor.get_action_dist_params(features)[0]
            else:
                pre_tanh = policy.actor.mu[:-1](features)
        elif isinstance(model, SAC):
            pre_tanh = policy.actor.get_action_dist_params(obs)[0]
        else:
            pre_tanh = policy.actor.mu[:-1](policy.actor.extract_features(obs, policy.actor.features_extractor))
    action = th.tanh(pre_tanh).requires_grad_(True)
    if isinstance(policy, MultiViewBasePolicy):
        q1 = policy.critic.q1_forward(critic_features, action)
    else:
        q1 = policy.critic.q1_forward(obs, action)
    (grad,) = th.autograd.grad(q1.sum(), action)
    return pre_tanh[0], float(q1.detach()), grad[0]


def rollout(model: OffPolicyAlgorithm, env_id: str, seed: int) -> dict[str, np.ndarray]:
    """
    One deterministic episode.

    :param model: the model
    :param env_id: the task it was trained on
    :param seed: the reset seed
    :return: per step: ``pre_tanh`` and ``action`` (action_dim,), ``grad`` (dQ1/da), ``q1``, ``reward``,
        ``x_velocity`` (NaN where the task does not report one); and ``terminated`` (one value)
    """
    env = gym.make(env_id)
    observation, _ = env.reset(seed=seed)
    multi_view = isinstance(model.policy, MultiViewBasePolicy)
    state = model.policy.initial_state(1) if multi_view else None  # type: ignore[operator]
    rows: dict[str, list] = {name: [] for name in ("pre_tanh", "action", "grad", "q1", "reward", "x_velocity")}
    done, start, terminated = False, True, False
    while not done:
        pre_tanh, q1, grad = actor_and_critic(model, observation, state)
        action = th.tanh(pre_tanh).numpy()
        if multi_view:
            # The windows move on through predict, the way evaluation runs the policy
            _, state = model.predict(observation[None], state=state, episode_start=np.array([start]), deterministic=True)
        start = False
        rows["pre_tanh"].append(pre_tanh.numpy())
        rows["action"].append(action)
        rows["grad"].append(grad.numpy())
        rows["q1"].append(q1)
        observation, reward, terminated, truncated, info = env.step(model.policy.unscale_action(action))
        rows["reward"].append(float(reward))
        rows["x_velocity"].append(float(info.get("x_velocity", np.nan)))
        done = terminated or truncated
    env.close()
    return {**{name: np.array(values) for name, values in rows.items()}, "terminated": np.array(terminated)}


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """
    :param rewards: (T,) one episode's rewards
    :param gamma: the discount
    :return: (T,) at each step the discounted sum of the rewards from it to the episode's end
    """
    returns = np.zeros(len(rewards))
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns


def summarise(episodes: list[dict[str, np.ndarray]], gamma: float, horizon: int) -> dict[str, float | None]:
    """
    :param episodes: from :func:`rollout`
    :param gamma: the model's discount
    :param horizon: steps at the end of a truncated episode whose discounted return is cut short, left out of the
        calibration (all of a terminated episode's steps count: its return ends there)
    :return: the measures, pooled over the episodes' steps
    """
    pre_tanh = np.concatenate([episode["pre_tanh"] for episode in episodes])
    action = np.concatenate([episode["action"] for episode in episodes])
    grad = np.concatenate([episode["grad"] for episode in episodes])
    q1, returns = [], []
    for episode in episodes:
        kept = len(episode["reward"]) if bool(episode["terminated"]) else max(len(episode["reward"]) - horizon, 0)
        q1.append(episode["q1"][:kept])
        returns.append(discounted_returns(episode["reward"], gamma)[:kept])
    q1_kept, returns_kept = np.concatenate(q1), np.concatenate(returns)
    inward = grad * np.sign(action) < 0
    saturated = np.abs(action) > SATURATED
    velocities = np.concatenate([episode["x_velocity"] for episode in episodes])
    return {
        "return": float(np.mean([episode["reward"].sum() for episode in episodes])),
        "episode_steps": float(np.mean([len(episode["reward"]) for episode in episodes])),
        # None where the task reports no x-velocity (JSON has no NaN)
        "x_velocity": float(np.mean(velocities)) if not np.isnan(velocities).any() else None,
        "saturated": float(saturated.mean()),
        "pre_tanh_mean": float(np.abs(pre_tanh).mean()),
        "pre_tanh_max": float(np.abs(pre_tanh).max()),
        "pinned": float(((np.abs(pre_tanh) > PINNED_PRE_TANH) & inward).mean()),
        "saturated_inward": float(inward[saturated].mean()) if saturated.any() else 0.0,
        # None where no step's discounted tail lies in its episode (episodes no longer than the horizon)
        "q1": float(q1_kept.mean()) if len(q1_kept) else None,
        "discounted_return": float(returns_kept.mean()) if len(returns_kept) else None,
        "calibration_steps": int(len(q1_kept)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_model_arguments(parser, list(ALGOS), RESULTS)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=2000, help="reset seeds from here (not the training seeds)")
    parser.add_argument("--horizon", type=int, default=500, help="a truncated episode's last steps left out of calibration")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    model = load_model(parser, args, ALGOS)
    episodes = [rollout(model, args.env, args.seed + i) for i in range(args.episodes)]
    summary = summarise(episodes, model.gamma, args.horizon)
    print(json.dumps(summary, indent=1))
    if args.record:
        record = model_record(
            args,
            model.num_timesteps,
            episodes=args.episodes,
            seed=args.seed,
            horizon=args.horizon,
            pinned_pre_tanh=PINNED_PRE_TANH,
            **summary,
        )
        append_result(RESULTS, record)


if __name__ == "__main__":
    main()
