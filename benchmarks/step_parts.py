"""
Where a training step's time goes, part by part, for SB3 TD3 and MVRL (with ``--sac``, SB3 SAC and MVSAC), measured
side by side in one process.

Both models get the same MLP sizes and batch size on the same env and are warmed up past ``learning_starts``.
Each part is then timed on its own, in alternating blocks of ``--calls`` calls for the two models, and the
figure is the median over ``--repeats`` blocks, in milliseconds per call:

- ``sample``: one batch from the replay buffer, as tensors;
- ``target``: the target Q-values (TD3: target encoder, target actor with smoothing noise, clipped double-Q; SAC: the
  target encoder, the next action sampled by the actor, the clipped minimum less the entropy term);
- ``encoder``: the multi-view critic encoder, forward and backward on one batch (part of ``critic``);
- ``critic``: one critic step, the target included (MVRL and MVSAC: their encoder and the future head's loss too);
- ``actor``: one actor step (TD3: every ``policy_delay`` gradient steps; SAC: every step, with the step of a learned
  entropy coefficient);
- ``polyak``: one update of the targets (TD3: every ``policy_delay`` gradient steps; SAC: every
  ``target_update_interval``);
- ``rollout``: one env step of ``learn`` without gradient steps (acting, the env, storing the transition).

``gradient_step`` is ``sample + critic + actor / actor_every + polyak / polyak_every``, what one gradient step costs.

    python benchmarks/step_parts.py --env HalfCheetah-v5 --threads 1
    python benchmarks/step_parts.py --env HalfCheetah-v5 --threads 1 --sac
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
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_mvrl import MVRL, MVSAC


def optimizer_step(optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
    """
    One step of SB3's pattern: the loss read on the host (SB3 logs it with ``.item()``), then the optimizer's step.

    :param optimizer: the optimizer
    :param loss: the loss to minimise
    """
    loss.item()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def critic_step(model: TD3 | SAC, data: Any, target_q_values: th.Tensor, scale: float) -> None:
    """
    SB3's critic step, shared by TD3 (``scale=1``) and SAC (``scale=0.5``).

    :param model: the model
    :param data: its batch
    :param target_q_values: the targets
    :param scale: the factor on the sum of the Q-networks' mean squared errors
    """
    critic_loss = scale * sum(F.mse_loss(q, target_q_values) for q in model.critic(data.observations, data.actions))
    assert isinstance(critic_loss, th.Tensor)
    optimizer_step(model.critic.optimizer, critic_loss)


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
        critic_step(model, data, target(), scale=1.0)

    def actor() -> None:
        optimizer_step(
            model.actor.optimizer, -model.critic.q1_forward(data.observations, model.actor(data.observations)).mean()
        )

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


def sac_parts(model: SAC, batch_size: int) -> dict[str, Callable[[], Any]]:
    """
    The parts of SB3's ``SAC.train``, as it computes them.

    :param model: a SAC model with a filled replay buffer
    :param batch_size: the batch size
    :return: one callable per part
    """
    assert model.replay_buffer is not None
    data = model.replay_buffer.sample(batch_size)

    def ent_coef() -> th.Tensor:
        return model.ent_coef_tensor if model.log_ent_coef is None else th.exp(model.log_ent_coef.detach())

    def target() -> th.Tensor:
        with th.no_grad():
            next_actions, next_log_prob = model.actor.action_log_prob(data.next_observations)
            next_q_values = th.cat(model.critic_target(data.next_observations, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            next_q_values = next_q_values - ent_coef() * next_log_prob.reshape(-1, 1)
            return data.rewards + (1 - data.dones) * model.gamma * next_q_values

    def critic() -> None:
        critic_step(model, data, target(), scale=0.5)

    def actor() -> None:
        actions_pi, log_prob = model.actor.action_log_prob(data.observations)
        log_prob = log_prob.reshape(-1, 1)
        coef = ent_coef()
        if model.ent_coef_optimizer is not None and model.log_ent_coef is not None:
            ent_coef_loss = -(model.log_ent_coef * (log_prob + model.target_entropy).detach()).mean()
            optimizer_step(model.ent_coef_optimizer, ent_coef_loss)
        min_qf_pi, _ = th.min(th.cat(model.critic(data.observations, actions_pi), dim=1), dim=1, keepdim=True)
        optimizer_step(model.actor.optimizer, (coef * log_prob - min_qf_pi).mean())

    def polyak() -> None:
        polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
        polyak_update(model.batch_norm_stats, model.batch_norm_stats_target, 1.0)

    return {
        "sample": lambda: model.replay_buffer.sample(batch_size),  # type: ignore[union-attr]
        "target": target,
        "critic": critic,
        "actor": actor,
        "polyak": polyak,
    }


def multi_view_parts(model: MVRL | MVSAC, batch_size: int) -> dict[str, Callable[[], Any]]:
    """
    The parts of ``MVRL.train`` or ``MVSAC.train``, through their own methods.

    :param model: an MVRL or MVSAC model with a filled replay buffer
    :param batch_size: the batch size
    :return: one callable per part
    """
    data = model.replay_buffer.sample(batch_size)
    losses: dict[str, list[th.Tensor]] = {name: [] for name in model._loss_names}
    # MVSAC's target and actor loss take the entropy coefficient of the step, as its _train_step passes it
    step_kwargs: dict[str, Any] = {}
    if isinstance(model, MVSAC):
        step_kwargs["ent_coef"] = model.ent_coef_tensor if model.log_ent_coef is None else th.exp(model.log_ent_coef.detach())

    def target() -> th.Tensor:
        return model._target_q_values(data, *step_kwargs.values())

    features, future_targets = model._critic_step(data, target(), losses)
    current = (data.observations, data.history_observations, data.history_actions, data.history_mask)

    def encoder() -> None:
        model.critic.features_extractor(*current).sum().backward()

    def actor() -> None:
        # The actor's part of each algorithm's _train_step (MVSAC's with the entropy coefficient's step)
        actor_features = model._actor_features(data, features)
        if isinstance(model, MVSAC):
            actions, log_prob = model.actor.action_log_prob(actor_features)
            log_prob = log_prob.reshape(-1, 1)
            model._entropy_step(log_prob, losses)
            actor_loss = model._actor_loss(features, actions, log_prob, *step_kwargs.values())
        else:
            actor_loss = model._actor_loss(features, actor_features)
        model._actor_step(actor_features, actor_loss, future_targets, losses)

    def clear(function: Callable[..., Any]) -> Callable[[], Any]:
        # The loss lists would grow over thousands of calls
        return lambda: (function(), [values.clear() for values in losses.values()])

    return {
        "sample": lambda: model.replay_buffer.sample(batch_size),
        "target": target,
        "encoder": encoder,
        "critic": clear(lambda: model._critic_step(data, target(), losses)),
        "actor": clear(actor),
        "polyak": model._polyak_update,
    }


def update_intervals(model: TD3 | SAC | MVRL | MVSAC) -> tuple[int, int]:
    """
    :param model: the model
    :return: every how many gradient steps the actor and the target update run
    """
    if isinstance(model, TD3 | MVRL):
        return model.policy_delay, model.policy_delay
    return 1, model.target_update_interval


def rollout_part(model: TD3 | SAC | MVRL | MVSAC, steps: int) -> Callable[[], Any]:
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
    parser.add_argument("--sac", action="store_true", help="SB3 SAC against MVSAC, instead of SB3 TD3 against MVRL")
    parser.add_argument("--out", type=Path, default=None, help="append the result as a JSON line")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    common: dict[str, Any] = dict(
        buffer_size=100_000, learning_starts=1_000, batch_size=args.batch_size, seed=0, device="cpu", verbose=0
    )
    base_name, name = ("sac", "mvsac") if args.sac else ("td3", "mvrl")
    base_class, multi_view_class = (SAC, MVSAC) if args.sac else (TD3, MVRL)
    models: dict[str, Any] = {
        base_name: base_class("MlpPolicy", args.env, policy_kwargs=dict(net_arch=args.net_arch), **common),
        name: multi_view_class("MlpMultiViewPolicy", args.env, policy_kwargs=dict(net_arch=args.net_arch), **common),
    }
    base_parts = sac_parts if args.sac else td3_parts
    parts: dict[str, dict[str, Callable[[], Any]]] = {}
    for model_name, model in models.items():
        model.learn(common["learning_starts"] + 200)
        model.policy.set_training_mode(True)
        make_parts = multi_view_parts if model_name == name else base_parts
        parts[model_name] = {**make_parts(model, args.batch_size), "rollout": rollout_part(model, 1)}
    milliseconds: dict[str, dict[str, list[float]]] = {key: {part: [] for part in fns} for key, fns in parts.items()}
    for _ in range(args.repeats):
        for part in parts[name]:
            for model_name, fns in parts.items():
                if part not in fns:
                    continue
                fns[part]()
                start = time.perf_counter()
                for _ in range(args.calls):
                    fns[part]()
                milliseconds[model_name][part].append((time.perf_counter() - start) * 1000 / args.calls)
    medians = {
        key: {part: float(np.median(values)) for part, values in by_part.items()} for key, by_part in milliseconds.items()
    }
    for model_name, model in models.items():
        part = medians[model_name]
        actor_every, polyak_every = update_intervals(model)
        part["gradient_step"] = part["sample"] + part["critic"] + part["actor"] / actor_every + part["polyak"] / polyak_every
        part["train_step"] = part["gradient_step"] + part["rollout"]
    result = {
        "env": args.env,
        "threads": args.threads,
        "net_arch": args.net_arch,
        "batch_size": args.batch_size,
        "machine": machine(),
        "code": commit(),
        "ms_per_call": {key: {part: round(value, 3) for part, value in by_part.items()} for key, by_part in medians.items()},
        f"ratio_{name}_over_{base_name}": {
            part: round(medians[name][part] / medians[base_name][part], 3)
            for part in medians[base_name]
            if part in medians[name]
        },
    }
    print(json.dumps(result, indent=2))
    if args.out is not None:
        append_result(args.out, result)


if __name__ == "__main__":
    main()
