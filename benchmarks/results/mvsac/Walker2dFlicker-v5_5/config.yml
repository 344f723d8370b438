!!python/object/apply:collections.OrderedDict
- - - learning_starts
    - 10000
  - - n_timesteps
    - 1000000.0
  - - policy
    - MlpMultiViewPolicy
