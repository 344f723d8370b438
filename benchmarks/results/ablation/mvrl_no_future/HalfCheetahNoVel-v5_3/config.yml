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
    - net_arch:
      - 400
      - 300
      views: !!python/tuple
      - history
      - present
