# MVSAC on the sb3_mvrl task suite (docs/envs.md) and on the fully observed originals: an entry for every env of
# mvrl.yml. The SAC settings are those of sac.yml (the RL Zoo's: SAC's defaults on MuJoCo, learning_starts 1e4;
# on Pendulum the gamma, learning rate and MLP of sac.yml), with the multi-view policy and MVRL's defaults for
# everything multi-view (history_length 15, clustering off, the history GRU's input at its default unit scale). As in
# mvrl.yml, the history GRU of HalfCheetah-v5 reads each observed dimension divided by max(1, its running RMS), and
# cluster_freq = n_timesteps / 10 for when clustering
# is turned on (`--hyperparams cluster_sample_ratio:0.15`); MVSAC's default cluster_freq (1e5) follows it for the
# 1e6-step entries.

# Used for envs that are not listed below
default: &mujoco-defaults
  n_timesteps: !!float 1e6
  policy: 'MlpMultiViewPolicy'
  learning_starts: 10000

# === MuJoCo ===
HalfCheetah-v5:
  <<: *mujoco-defaults
  policy_kwargs: "dict(history_unit_scale=True, history_scale_bound=1.0, history_scale_fixed=False)"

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
  learning_rate: !!float 1e-3
  cluster_freq: 2000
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
  <<: *pendulum-defaults
  n_timesteps: 30000
  cluster_freq: 3000
