# The demo stack (make demo's nodes) in ROS 2's YAML launch format:
#   cmaml-ros launch launch/demo.launch.yaml [task:=1258] [updates:=4] [steps_per_update:=3000]
#   [viz:=true] [filter:=lidar | filter:=critic critic:=FILE]
# viz:=true also serves the live Foxglove view on ws://127.0.0.1:8765 (viz_node).
# Set ROS_DOMAIN_ID first if other stacks run on this machine; discovery stays on localhost.
launch:
- arg: {name: task, default: "1258"}        # an env2 test-set task (make demo's draw, seed 0)
- arg: {name: updates, default: "4"}
# the learner's initialisation: a run directory or checkpoint, or random
- arg: {name: init, default: "cmaml_ros/models/cmaml-trpo-lag-protocol"}
- arg: {name: steps_per_update, default: "3000"}  # env steps a fine-tuning update collects
- arg: {name: cost_limit, default: "5.0"}
- arg: {name: cost_budget, default: "4.0"}  # the command gate at d - 1: every episode ends within d
- arg: {name: out, default: "runs/launch_$(stamp)"}  # new each run; a given out:= that exists is refused
- arg: {name: viz, default: "false"}
# a safety filter under the learner (none | lidar | critic): the safety_filter node between
# the learner's commands (then on cmd_vel_raw) and the sim's cmd_vel; critic: its risk file
- arg: {name: filter, default: "none"}
- arg: {name: critic, default: ""}
# what the recorder keeps ("['']" = every topic), e.g. record_topics:="['/step', '/cmd_vel', '/cost']"
- arg: {name: record_topics, default: "['']"}
- node:
    pkg: cmaml_ros
    exec: sim_node
    name: sim
    param:
    - {from: ../config/sim_node.yaml}
    - {name: task, value: $(var task)}
    - {name: cost_budget, value: $(var cost_budget)}
- node:
    pkg: cmaml_ros
    exec: safety_monitor
    name: safety_monitor
    param:
    - {from: ../config/safety_monitor.yaml}
    - {name: cost_limit, value: $(var cost_limit)}
- node:
    pkg: cmaml_ros
    exec: viz_node
    name: viz
    if: $(var viz)
- node:
    pkg: cmaml_ros
    exec: recorder
    name: recorder
    param:
    - {name: out, value: $(var out)/bag}
    - {name: topics, value: $(var record_topics)}
- node:
    pkg: cmaml_ros
    exec: safety_filter
    name: safety_filter
    if: $(not-equals $(var filter) none)
    param:
    - {from: ../config/safety_filter.yaml}
    - {name: rule, value: $(var filter)}
    - {name: critic, value: $(var critic)}
- node:
    pkg: cmaml_ros
    exec: learner_node
    name: learner
    on_exit: shutdown                   # the stack ends when fine-tuning is done
    remap:                              # behind the filter, when one runs
    - {from: cmd_vel, to: $(if $(not-equals $(var filter) none) cmd_vel_raw cmd_vel)}
    param:
    - {name: mode, value: finetune}
    - {name: init, value: $(var init)}
    - {name: finetune_profile, value: protocol}
    - {name: updates, value: $(var updates)}
    - {name: steps_per_update, value: $(var steps_per_update)}
    - {name: cost_limit, value: $(var cost_limit)}
    - {name: out, value: $(var out)/learner}
