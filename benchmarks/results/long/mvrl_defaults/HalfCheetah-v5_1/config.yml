!!python/object/apply:collections.OrderedDict
- - - learning_starts
    - 10000
  - - n_timesteps
    - 1000000.0
  - - noise_std
    - 0.1
  - - noise_type
    - normal
  - - policy
    - MlpMultiViewPolicy
  - - policy_kwargs
    - history_scale_bound: 2.0
      history_scale_fixed: true
      history_unit_scale: true
      net_arch:
      - 400
      - 300
