"""Gymnasium ids for the partially observed tasks, and ``make_pomdp`` to build any variant of any env."""

from typing import Any

import gymnasium as gym

from sb3_mvrl.envs.wrappers import (
    OBSERVATION_LAYOUTS,
    Flicker,
    GaussianNoise,
    RemovePosition,
    RemoveVelocity,
    SensorMissing,
    ZeroDimensions,
)

KINDS: dict[str, type[gym.ObservationWrapper]] = {
    "novel": RemoveVelocity,
    "nopos": RemovePosition,
    "flicker": Flicker,
    "noise": GaussianNoise,
    "missing": SensorMissing,
}
# Wrapper parameter accepted by each kind; every other keyword goes to the base env
KIND_PARAMS: dict[str, str] = {"novel": "indices", "nopos": "indices", "flicker": "p", "noise": "sigma", "missing": "p"}
DEFAULT_PARAMS: dict[str, dict[str, float]] = {"flicker": {"p": 0.2}, "noise": {"sigma": 0.1}, "missing": {"p": 0.1}}

BASE_ENV_IDS: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Pendulum-v1")
# Suffix of the registered id -> kind
VARIANTS: dict[str, str] = {"NoVel": "novel", "NoPos": "nopos", "Flicker": "flicker", "Noise": "noise", "Missing": "missing"}
# Ids that rl-zoo3 registers itself (PendulumNoVel-v1 zeroes the velocity instead of dropping it): not variants of
# ours, registered here only when absent, with the RL Zoo's behaviour, so that they work without importing rl_zoo3
EXTERNAL_IDS: frozenset[str] = frozenset({"PendulumNoVel-v1"})

ENTRY_POINT = "sb3_mvrl.envs.registration:pomdp_entry_point"
MASK_VELOCITY_ENTRY_POINT = "sb3_mvrl.envs.registration:mask_velocity_entry_point"


def pomdp_env_id(env_id: str, variant: str) -> str:
    """
    Name of a variant of a base task, e.g. ``("HalfCheetah-v5", "NoVel") -> "HalfCheetahNoVel-v5"``.

    :param env_id: Base gymnasium id (``Name-vN``)
    :param variant: One of the keys of ``VARIANTS``
    :return: The id of the variant
    """
    name, version = env_id.rsplit("-v", 1)
    return f"{name}{variant}-v{version}"


def base_env_id(env_id: str) -> str:
    """
    The fully observed original of a variant's id, e.g. ``"HalfCheetahNoVel-v5" -> "HalfCheetah-v5"`` (the inverse of
    :func:`pomdp_env_id`; ``PendulumNoVel-v1`` gives ``Pendulum-v1`` too). Any other id is returned as it is.

    :param env_id: A gymnasium id
    :return: The id of its fully observed original
    """
    if "-v" not in env_id:
        return env_id
    name, version = env_id.rsplit("-v", 1)
    for variant in VARIANTS:
        if name.endswith(variant) and len(name) > len(variant):
            return f"{name[: -len(variant)]}-v{version}"
    return env_id


POMDP_ENV_IDS: tuple[str, ...] = tuple(
    env_id
    for env_id in (pomdp_env_id(base, variant) for base in BASE_ENV_IDS for variant in VARIANTS)
    if env_id not in EXTERNAL_IDS
)


def _check_kind(kind: Any) -> str:
    valid = ", ".join(repr(k) for k in KINDS)
    if not isinstance(kind, str) or kind.lower() not in KINDS:
        raise ValueError(f"Unknown kind {kind!r}, valid kinds are: {valid}")
    return kind.lower()


def _split_kwargs(kind: str, kwargs: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    # Fail on a parameter of another kind rather than passing it on to the base env, which would give a confusing error
    own = KIND_PARAMS[kind]
    misplaced = sorted(set(KIND_PARAMS.values()) & kwargs.keys() - {own})
    if misplaced:
        raise TypeError(f"kind={kind!r} does not take {', '.join(misplaced)}; its parameter is {own!r}")
    wrapper_kwargs = {own: kwargs[own]} if own in kwargs else {}
    env_kwargs = {key: value for key, value in kwargs.items() if key != own}
    return wrapper_kwargs, env_kwargs


def _registered_kwargs(env_id: str, kind: str) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"env_id": env_id, "kind": kind}
    if kind in ("novel", "nopos"):
        layout = OBSERVATION_LAYOUTS[env_id]
        kwargs["indices"] = layout.velocity if kind == "novel" else layout.position
    kwargs.update(DEFAULT_PARAMS.get(kind, {}))
    return kwargs


def make_pomdp(env_id: str | gym.Env, kind: str, *, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """
    Build a partially observed variant of an env with a 1-D Box observation space.

    :param env_id: A gymnasium id (made with ``gym.make``) or an already built env, which is wrapped as is
    :param kind: ``"novel"`` (drop velocities), ``"nopos"`` (drop positions), ``"flicker"`` (blank the whole
        observation with probability ``p``), ``"noise"`` (add Gaussian noise of std ``sigma``) or ``"missing"``
        (zero each dimension with probability ``p``)
    :param render_mode: Render mode of the base env (only when ``env_id`` is an id)
    :param kwargs: The wrapper's parameter (``indices`` for novel/nopos, ``p`` for flicker/missing, ``sigma``
        for noise); any other keyword is passed to ``gym.make`` of the base env (only when ``env_id`` is an id)
    :return: The wrapped env
    """
    kind = _check_kind(kind)
    wrapper_kwargs, env_kwargs = _split_kwargs(kind, kwargs)
    if isinstance(env_id, gym.Env):
        if env_kwargs or render_mode is not None:
            raise TypeError(
                f"make_pomdp got an already built env, so it cannot pass {sorted(env_kwargs) or ['render_mode']} to it: "
                "pass a gymnasium id instead, or set these options when building the env"
            )
        env = env_id
    elif isinstance(env_id, str):
        env = gym.make(env_id, render_mode=render_mode, **env_kwargs)
    else:
        raise TypeError(f"env_id must be a gymnasium id (str) or a gymnasium.Env, got {type(env_id).__name__}")
    return KINDS[kind](env, **wrapper_kwargs)


def _raw_base_env(env_id: str, render_mode: str | None, **env_kwargs: Any) -> tuple[gym.Env, bool]:
    """
    The raw base env of a registered id: the outer ``gym.make`` adds TimeLimit, OrderEnforcing and the env checker
    around the wrapper, so the base's own copies are dropped rather than stacked.

    :param env_id: Base gymnasium id
    :param render_mode: Render mode asked of the registered id
    :param env_kwargs: Options for the base env
    :return: the raw base env, and whether the frames are to be collected: for a ``*_list`` mode the base renders
        in its single-frame mode and the caller wraps ``RenderCollection`` outside the wrapper, as ``gym.make`` does
        for the base id (its own ``RenderCollection`` would be dropped with the other wrappers)
    """
    collect = render_mode is not None and render_mode.endswith("_list")
    if collect:
        render_mode = render_mode.removesuffix("_list")
    return gym.make(env_id, render_mode=render_mode, **env_kwargs).unwrapped, collect


def pomdp_entry_point(env_id: str, kind: str, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """
    Entry point of the registered ids: ``gym.make`` passes the registered kwargs here.

    :param env_id: Base gymnasium id
    :param kind: One of ``KINDS``
    :param render_mode: Render mode of the base env
    :param kwargs: The wrapper's parameter (see ``make_pomdp``) and options for the base env
    :return: The wrapper around the raw base env
    """
    kind = _check_kind(kind)
    wrapper_kwargs, env_kwargs = _split_kwargs(kind, kwargs)
    env, collect = _raw_base_env(env_id, render_mode, **env_kwargs)
    layout = OBSERVATION_LAYOUTS.get(env_id)
    if (
        layout is not None
        and kind in ("novel", "nopos")
        and tuple(wrapper_kwargs.get("indices", ())) == _registered_kwargs(env_id, kind)["indices"]
        and env.observation_space.shape != (layout.size,)
    ):
        raise ValueError(
            f"The options {env_kwargs} change the observation layout of {env_id} (shape {env.observation_space.shape} "
            f"instead of ({layout.size},)), so the registered indices do not apply: pass indices=... or use "
            f"sb3_mvrl.envs.make_pomdp({env_id!r}, {kind!r}, ...), which reads the layout from the env"
        )
    wrapped = KINDS[kind](env, **wrapper_kwargs)
    return gym.wrappers.RenderCollection(wrapped) if collect else wrapped


def mask_velocity_entry_point(env_id: str, render_mode: str | None = None) -> gym.Env:
    """
    Entry point of the RL Zoo's ``NoVel`` ids when rl_zoo3 has not registered them: the base env with its velocity
    dimensions zeroed, the observation space unchanged, as ``rl_zoo3.wrappers.MaskVelocityWrapper`` does.

    The wrapper is a :class:`~sb3_mvrl.envs.wrappers.ZeroDimensions`, whose indices ``env.spec`` records, so
    ``gym.make(env.spec)`` rebuilds the same env and the id passes gymnasium's ``check_env``.

    :param env_id: Base gymnasium id
    :param render_mode: Render mode of the base env
    :return: The wrapper around the raw base env (the outer ``gym.make`` adds the TimeLimit)
    """
    env, collect = _raw_base_env(env_id, render_mode)
    wrapped = ZeroDimensions(env, OBSERVATION_LAYOUTS[env_id].velocity)
    return gym.wrappers.RenderCollection(wrapped) if collect else wrapped


def unregister_zoo_envs() -> None:
    """Remove the ids of ``EXTERNAL_IDS`` registered here, before rl_zoo3 registers its own (it would warn)."""
    for env_id in EXTERNAL_IDS:
        if env_id in gym.registry and gym.registry[env_id].entry_point == MASK_VELOCITY_ENTRY_POINT:
            del gym.registry[env_id]


def register_pomdp_envs() -> list[str]:
    """
    Register the ids of ``POMDP_ENV_IDS`` with gymnasium (done on ``import sb3_mvrl``).

    Ids that are already registered (by an earlier call or by another package) are left untouched, so calling
    this again neither warns nor overrides anything. The RL Zoo's ``PendulumNoVel-v1`` is registered too when
    absent (see ``mask_velocity_entry_point``); importing ``rl_zoo3.import_envs`` afterwards replaces it with
    the RL Zoo's own, and ``sb3_mvrl.zoo`` removes it first so that gymnasium does not warn.

    :return: The ids registered by this call
    """
    registered = []
    for base in BASE_ENV_IDS:
        if base not in gym.registry:
            continue
        for variant, kind in VARIANTS.items():
            env_id = pomdp_env_id(base, variant)
            if env_id in gym.registry:
                continue
            entry_point, kwargs = (
                (MASK_VELOCITY_ENTRY_POINT, {"env_id": base})
                if env_id in EXTERNAL_IDS
                else (ENTRY_POINT, _registered_kwargs(base, kind))
            )
            gym.register(
                id=env_id, entry_point=entry_point, kwargs=kwargs, max_episode_steps=gym.registry[base].max_episode_steps
            )
            registered.append(env_id)
    return registered
