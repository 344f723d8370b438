!!python/object/apply:collections.OrderedDict
- - - buffer_size
    - 200000
  - - cluster_freq
    - 3000
  - - gamma
    - 0.98
  - - history_learning_rate
    - null
  - - learning_rate
    - 0.0003
  - - learning_starts
    - 10000
  - - n_timesteps
    - 30000
  - - policy
    - MlpMultiViewPolicy
  - - policy_kwargs
    - future_trains_present: false
      history_gain: 1.0
