"""A short learning check that can fail: MVRL solves Pendulum-v1 on a small budget."""

import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_mvrl import MVRL

# Budget: 6,000 steps, 1,000 of them random, one gradient step per env step. Smaller networks than the
# defaults keep the test under two minutes on 2 cores; everything else is MVRL's default except the
# discount and learning rate of rl-zoo3's Pendulum settings.
BUDGET = 6_000


def test_pendulum_learns():
    th.set_num_threads(1)
    model = MVRL(
        "MlpMultiViewPolicy",
        make_vec_env("Pendulum-v1", n_envs=1, seed=0),
        gamma=0.98,
        learning_rate=1e-3,
        learning_starts=1_000,
        policy_kwargs=dict(net_arch=[64, 64], history_hidden_size=32),
        seed=0,
        device="cpu",
    )
    model.learn(BUDGET)
    mean, _ = evaluate_policy(model, make_vec_env("Pendulum-v1", n_envs=1, seed=123), n_eval_episodes=10)
    assert mean > -400, f"mean evaluation return {mean:.0f} after {BUDGET} steps"
