# MVRL on the sb3_mvrl task suite (docs/envs.md) and on the fully observed originals.
# Budget, exploration noise, learning_starts and MLP sizes are those of td3.yml, so that comparisons are fair;
# everything else is MVRL's default (learning rate 3e-4, batch 256, tau 0.02, history_length 15, ...).
# Clustering is off by default (cluster_sample_ratio=0, docs/design.md); `--hyperparams cluster_sample_ratio:0.15`
# turns it on. Schedule rule for then: cluster_freq = n_timesteps / 10, so that every run clusters 10 times (the
# paper: every 1e5 steps in 1e6). MVRL's default cluster_freq (1e5) follows it for the 1e6-step entries.

# Used for envs that are not listed below
default: &mujoco-defaults
  n_timesteps: !!float 1e6
  policy: 'MlpMultiViewPolicy'
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"

# === MuJoCo ===
# Every task is at the class defaults but one: the history GRU reads each observed dimension divided by max(1, RMS / 2),
# the RMS fitted on the exploration steps (docs/design.md, "One input scaling for every task"); on HalfCheetahNoVel-v5,
# HopperNoVel-v5 and Hopper-v5 that divides nothing. Walker2d-v5 and Hopper-v5 are at the defaults since their tuning
# runs (118% and 245% of TD3, seeds 100 and 101). HalfCheetah-v5 keeps a per-task scale, each dimension divided by
# max(1, its running RMS): the default reached 81.5% of TD3 there (tuning seeds 100 to 103), short of the rule's 90%,
# and 66.5% at 1e6 steps (the long suite, seed 1).
HalfCheetah-v5:
  <<: *mujoco-defaults
  policy_kwargs: "dict(net_arch=[400, 300], history_unit_scale=True, history_scale_bound=1.0, history_scale_fixed=False)"

HalfCheetahNoVel-v5:
  <<: *mujoco-defaults

HalfCheetahNoPos-v5:
  <<: *mujoco-defaults

HalfCheetahFlicker-v5:
  <<: *mujoco-defaults

HalfCheetahNoise-v5:
  <<: *mujoco-defaults

HalfCheetahMissing-v5:
  <<: *mujoco-defaults

Hopper-v5:
  <<: *mujoco-defaults

HopperNoVel-v5:
  <<: *mujoco-defaults

HopperNoPos-v5:
  <<: *mujoco-defaults

HopperFlicker-v5:
  <<: *mujoco-defaults

HopperNoise-v5:
  <<: *mujoco-defaults

HopperMissing-v5:
  <<: *mujoco-defaults

Walker2d-v5:
  <<: *mujoco-defaults

Walker2dNoVel-v5:
  <<: *mujoco-defaults

Walker2dNoPos-v5:
  <<: *mujoco-defaults

Walker2dFlicker-v5:
  <<: *mujoco-defaults

Walker2dNoise-v5:
  <<: *mujoco-defaults

Walker2dMissing-v5:
  <<: *mujoco-defaults

Ant-v5:
  <<: *mujoco-defaults

AntNoVel-v5:
  <<: *mujoco-defaults

AntNoPos-v5:
  <<: *mujoco-defaults

AntFlicker-v5:
  <<: *mujoco-defaults

AntNoise-v5:
  <<: *mujoco-defaults

AntMissing-v5:
  <<: *mujoco-defaults

# === Pendulum ===
Pendulum-v1: &pendulum-defaults
  n_timesteps: 20000
  policy: 'MlpMultiViewPolicy'
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 10000
  cluster_freq: 2000
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"

PendulumNoPos-v1:
  <<: *pendulum-defaults

PendulumFlicker-v1:
  <<: *pendulum-defaults

PendulumNoise-v1:
  <<: *pendulum-defaults

PendulumMissing-v1:
  <<: *pendulum-defaults

# The RL Zoo's id (velocity zeroed rather than dropped): 30000 steps instead of 20000
PendulumNoVel-v1:
  # MVRL's own MLP ([256, 256]), learning rate and exploration noise (Gaussian, std 0.1, as TD3's)
  n_timesteps: 30000
  policy: 'MlpMultiViewPolicy'
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 10000
  cluster_freq: 3000
