!!python/object/apply:collections.OrderedDict
- - - buffer_size
    - 200000
  - - cluster_freq
    - 3000
  - - gamma
    - 0.98
  - - learning_starts
    - 10000
  - - n_steps
    - 3
  - - n_timesteps
    - 30000
  - - policy
    - MlpMultiViewPolicy
  - - policy_kwargs
    - history_scale_bound: 2.0
      history_scale_fixed: true
      history_unit_scale: true
