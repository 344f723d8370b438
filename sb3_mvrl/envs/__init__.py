"""Partially observed variants of continuous-control tasks; importing this module registers their gymnasium ids."""

from sb3_mvrl.envs.registration import (
    BASE_ENV_IDS,
    KINDS,
    POMDP_ENV_IDS,
    base_env_id,
    make_pomdp,
    pomdp_env_id,
    register_pomdp_envs,
)
from sb3_mvrl.envs.wrappers import (
    OBSERVATION_LAYOUTS,
    Flicker,
    GaussianNoise,
    ObservationLayout,
    RemovePosition,
    RemoveVelocity,
    SensorMissing,
    ZeroDimensions,
    observation_layout,
)

register_pomdp_envs()

__all__ = [
    "BASE_ENV_IDS",
    "KINDS",
    "OBSERVATION_LAYOUTS",
    "POMDP_ENV_IDS",
    "Flicker",
    "GaussianNoise",
    "ObservationLayout",
    "RemovePosition",
    "RemoveVelocity",
    "SensorMissing",
    "ZeroDimensions",
    "base_env_id",
    "make_pomdp",
    "observation_layout",
    "pomdp_env_id",
    "register_pomdp_envs",
]
