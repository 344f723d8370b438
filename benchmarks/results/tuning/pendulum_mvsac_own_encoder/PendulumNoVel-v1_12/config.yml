!!python/object/apply:collections.OrderedDict
- - - buffer_size
    - 200000
  - - cluster_freq
    - 3000
  - - gamma
    - 0.98
  - - learning_rate
    - 0.001
  - - learning_starts
    - 10000
  - - n_timesteps
    - 30000
  - - policy
    - MlpMultiViewPolicy
  - - policy_kwargs
    - net_arch:
      - 400
      - 300
      share_features_extractor: false
