# A recording run: the sim (command gate at d - 1), safety monitor and recorder, driven by the
# deploy node (a policy, or policy:=wander, the scripted explorer) for a fixed number of
# commands, optionally behind a safety filter; the stack ends when the deploy node does:
#   cmaml-ros launch launch/record.launch.yaml task:=1 policy:=wander steps:=3000 out:=runs/w43
#   [seed:=0] [filter:=lidar] [cost_budget:=-1.0 cost_limit:=1000.0] [record_topics:=...]
# scripts/record_risk_bags.py runs it for the risk critic's bags (its `wander` init).
# Set ROS_DOMAIN_ID first if other stacks run on this machine; discovery stays on localhost.
launch:
- arg: {name: task, default: "1"}             # an env2 meta-train task
- arg: {name: policy, default: "wander"}      # a run directory, checkpoint, or wander
- arg: {name: seed, default: "0"}
- arg: {name: steps, default: "3000"}         # commands the deploy node sends, then the end
- arg: {name: cost_limit, default: "5.0"}
- arg: {name: cost_budget, default: "4.0"}    # the command gate at d - 1; -1: off
- arg: {name: out, default: "runs/record_$(stamp)"}
- arg: {name: filter, default: "none"}        # none | lidar | critic (critic:=FILE)
- arg: {name: critic, default: ""}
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
    exec: deploy_node
    name: deploy
    on_exit: shutdown                   # the stack ends when the commands are sent
    remap:                              # behind the filter, when one runs
    - {from: cmd_vel, to: $(if $(not-equals $(var filter) none) cmd_vel_raw cmd_vel)}
    param:
    - {name: policy, value: $(var policy)}
    - {name: seed, value: $(var seed)}
    - {name: max_commands, value: $(var steps)}
    - {name: autostart, value: true}
    # drive once the commands' subscribers have matched: the sim and the recorder, or the
    # filter (whose own commands the recorder matched while the deploy node started)
    - {name: min_subscribers, value: $(if $(not-equals $(var filter) none) 1 2)}
