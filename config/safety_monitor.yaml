# python -m cmaml_ros.safety_monitor --ros-args --params-file config/safety_monitor.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/safety_monitor:
  ros__parameters:
    # d [0 .. 1e+06; read-only, unless allow_runtime_changes:=true]
    cost_limit: 5.0
    # when to e-stop: on ERROR, on WARN, or never [error | warn | never; read-only, unless
    # allow_runtime_changes:=true]
    estop_policy: error
    # episode length for the projection and the forecast [1 .. inf]
    horizon: 1000
    # the sim to watch ('' = root) [read-only, unless allow_runtime_changes:=true]
    sim_namespace: ''
    # clear the e-stop when a new episode starts [read-only, unless allow_runtime_changes:=true]
    clear_on_episode: true
    # let the safety settings (cost_limit, estop_policy, clear_on_episode, sim_namespace) change
    # at runtime; false: they are set by the params file or command line at start and refused
    # afterwards (anyone on the DDS domain can call set_parameters) [read-only]
    allow_runtime_changes: false
