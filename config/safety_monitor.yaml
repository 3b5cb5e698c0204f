# python -m cmaml_ros.safety_monitor --ros-args --params-file config/safety_monitor.yaml
/**/safety_monitor:
  ros__parameters:
    cost_limit: 5.0        # d (the paper's TRPO-Lag limit)
    estop_policy: error    # error | warn | never
    horizon: 1000          # episode length for the projection and the forecast
    clear_on_episode: true # a new episode clears the e-stop
    sim_namespace: ""      # the sim to watch
    allow_runtime_changes: false  # let the safety settings above change at runtime (read-only)
