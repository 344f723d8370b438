!!python/object/apply:collections.OrderedDict
- - - cluster_freq
    - 10000
  - - history_learning_rate
    - 0.0001
  - - learning_rate
    - 0.001
  - - learning_starts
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
    - history_gain: 0.1
      net_arch:
      - 400
      - 300
      views: !!python/tuple
      - history
      - present
      - future
