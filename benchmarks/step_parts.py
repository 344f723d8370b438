"""
Where a training step's time goes, part by part, for SB3 TD3 and MVRL, measured side by side in one process.

Both models get the same MLP sizes and batch size on the same env and are warmed up past ``learning_starts``.
Each part is then timed on its own, in alternating blocks of ``--calls`` calls for the two models, and the
figure is the median over ``--repeats`` blocks, in milliseconds per call:

- ``sample``: one batch from the replay buffer, as tensors;
- ``target``: the target Q-values (target encoder, target actor with smoothing noise, clipped double-Q);
- ``encoder``: MVRL's critic encoder, forward and backward on one batch (part of ``critic``);
- ``critic``: one critic step, the target included (MVRL: its encoder and the future head's loss too);
- ``actor``: one actor step (run every ``policy_delay`` gradient steps);
- ``polyak``: one update of the targets (every ``policy_delay`` gradient steps);
- ``rollout``: one env step of ``learn`` without gradient steps (acting, the env, storing the transition).

``gradient_step`` is ``sample + critic + (actor + polyak) / policy_delay``, what one gradient step costs.

    python benchmarks/step_parts.py --env HalfCheetah-v5 --threads 1
"""

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from results_io import append_result, commit, machine
from stable_baselines3 import TD3
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_mvrl import MVRL


def td3_parts(model: TD3, batch_size: int) -> dict[str, Callable[[], Any]]:
    """
    The parts of SB3's ``TD3.train``, as it computes them.

    :param model: a TD3 model with a filled replay buffer
    :param batch_size: the batch size
    :return: one callable per part
    """
    assert model.replay_buffer is not None
    data = model.replay_buffer.sample(batch_size)

    def target() -> th.Tensor:
        with th.no_grad():
            noise = data.actions.clone().data.normal_(0, model.target_policy_noise)
            noise = noise.clamp(-model.target_noise_clip, model.target_noise_clip)
            next_actions = (model.actor_target(data.next_observations) + noise).clamp(-1, 1)
            next_q_values = th.cat(model.critic_target(data.next_observations, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            return data.rewards + (1 - data.dones) * model.gamma * next_q_values

    def critic() -> None:
        target_q_values = target()
        critic_loss = sum(F.mse_loss(q, target_q_values) for q in model.critic(data.observations, data.actions))
        assert isinstance(critic_loss, th.Tensor)
        critic_loss.item()
        model.critic.optimizer.zero_grad()
        critic_loss.backward()
        model.critic.optimizer.step()

    def actor() -> None:
        actor_loss = -model.critic.q1_forward(data.observations, model.actor(data.observations)).mean()
        actor_loss.item()
        model.actor.optimizer.zero_grad()
        actor_loss.backward()
        model.actor.optimizer.step()

    def polyak() -> None:
        polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
        polyak_update(model.actor.parameters(), model.actor_target.parameters(), model.tau)

    return {
        "sample": lambda: model.replay_buffer.sample(batch_size),  # type: ignore[union-attr]
        "target": target,
        "critic": critic,
        "actor": actor,
        "polyak": polyak,
    }


def mvrl_parts(model: MVRL, batch_size: int) -> dict[str, Callable[[], Any]]:
    """
    The parts of ``MVRL.train``, through its own methods.

    :param model: an MVRL model with a filled replay buffer
    :param batch_size: the batch size
    :return: one callable per part
    """
    data = model.replay_buffer.sample(batch_size)
    losses: dict[str, list[th.Tensor]] = {"actor_loss": [], "critic_loss": [], "future_loss": []}
    features, future_targets = model._critic_step(data, model._target_q_values(data), losses)
    current = (data.observations, data.history_observations, data.history_actions, data.history_mask)

    def encoder() -> None:
        model.critic.features_extractor(*current).sum().backward()

    def polyak() -> None:
        with th.no_grad():
            th._foreach_lerp_(model._target_parameters, model._online_parameters, model.tau)

    def clear(function: Callable[..., Any]) -> Callable[[], Any]:
        # The loss lists would grow over thousands of calls
        return lambda: (function(), [values.clear() for values in losses.values()])

    return {
        "sample": lambda: model.replay_buffer.sample(batch_size),
        "target": lambda: model._target_q_values(data),
        "encoder": encoder,
        "critic": clear(lambda: model._critic_step(data, model._target_q_values(data), losses)),
        "actor": clear(lambda: model._actor_step(data, features, future_targets, losses)),
        "polyak": polyak,
    }


def rollout_part(model: TD3 | MVRL, steps: int) -> Callable[[], Any]:
    """
    :param model: the model
    :param steps: env steps per call
    :return: a callable that runs ``steps`` env steps of ``learn`` with no gradient step
    """

    def rollout() -> None:
        gradient_steps = model.gradient_steps
        model.gradient_steps = 0
        model.learn(steps, reset_num_timesteps=False)
        model.gradient_steps = gradient_steps

    return rollout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--calls", type=int, default=50, help="calls per block")
    parser.add_argument("--repeats", type=int, default=5, help="blocks per part and model")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[400, 300])
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--out", type=Path, default=None, help="append the result as a JSON line")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    common: dict[str, Any] = dict(
        buffer_size=100_000, learning_starts=1_000, batch_size=args.batch_size, seed=0, device="cpu", verbose=0
    )
    td3 = TD3("MlpPolicy", args.env, policy_kwargs=dict(net_arch=args.net_arch), **common)
    mvrl = MVRL("MlpMultiViewPolicy", args.env, policy_kwargs=dict(net_arch=args.net_arch), **common)
    parts: dict[str, dict[str, Callable[[], Any]]] = {}
    for name, model, make_parts in (("td3", td3, td3_parts), ("mvrl", mvrl, mvrl_parts)):
        model.learn(common["learning_starts"] + 200)
        model.policy.set_training_mode(True)
        parts[name] = {**make_parts(model, args.batch_size), "rollout": rollout_part(model, 1)}  # type: ignore[operator]
    milliseconds: dict[str, dict[str, list[float]]] = {name: {part: [] for part in fns} for name, fns in parts.items()}
    for _ in range(args.repeats):
        for part in parts["mvrl"]:
            for name, fns in parts.items():
                if part not in fns:
                    continue
                fns[part]()
                start = time.perf_counter()
                for _ in range(args.calls):
                    fns[part]()
                milliseconds[name][part].append((time.perf_counter() - start) * 1000 / args.calls)
    medians = {
        name: {part: float(np.median(values)) for part, values in by_part.items()} for name, by_part in milliseconds.items()
    }
    for name, model in (("td3", td3), ("mvrl", mvrl)):
        part = medians[name]
        part["gradient_step"] = part["sample"] + part["critic"] + (part["actor"] + part["polyak"]) / model.policy_delay
        part["train_step"] = part["gradient_step"] + part["rollout"]
    result = {
        "env": args.env,
        "threads": args.threads,
        "net_arch": args.net_arch,
        "batch_size": args.batch_size,
        "machine": machine(),
        "code": commit(),
        "ms_per_call": {name: {part: round(value, 3) for part, value in by_part.items()} for name, by_part in medians.items()},
        "ratio_mvrl_over_td3": {
            part: round(medians["mvrl"][part] / medians["td3"][part], 3) for part in medians["td3"] if part in medians["mvrl"]
        },
    }
    print(json.dumps(result, indent=2))
    if args.out is not None:
        append_result(args.out, result)


if __name__ == "__main__":
    main()
