!!python/object/apply:collections.OrderedDict
- - - learning_starts
    - 10000
  - - n_timesteps
    - 1000000.0
  - - policy
    - MlpMultiViewPolicy
  - - policy_kwargs
    - dict(history_unit_scale=True, history_scale_bound=1.0, history_scale_fixed=False)
