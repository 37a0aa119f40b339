# What each role of a cell may do on the Zenoh network: the router's allow-list, generated per cell by
# `scancell secure init` (service/security.py). Keys are relative to scancell/{cell_id}/, except those
# that begin with "/": absolute, with {cell} the cell id (the ROS 2 mirror's keys, outside the cell's root);
# the router denies everything not listed (default_permission: deny; allow rules only, since a
# deny-list is bypassed by wildcard keys). Operations:
#   publish    put on the keys (and learn which subscribers match)
#   subscribe  declare a subscriber and receive what is put
#   serve      declare a queryable, receive queries, reply
#   query      send queries, receive replies (and learn which queryables match)
#   token      declare a liveliness token
#   watch      liveliness subscriber and liveliness queries
controller:
  query: [planner/plan, pareto/**, planner/progress/**, planner/result/**, planner/selection/**, robot/status]
  subscribe: [planner/progress/*, pareto/*, planner/result/*, planner/selection/*, robot/status, scanner/cloud/**,
              scanner/quality/*]
  publish: [robot/stop]
  watch: [alive/**]
operator:
  query: [planner/select, pareto/**, planner/progress/**, planner/result/**, planner/selection/**, robot/status]
  subscribe: [planner/progress/*, pareto/*, planner/result/*, planner/selection/*, planner/refused/*, robot/status,
              robot/joint_states,
              robot/trajectory, scanner/cloud/**, scanner/quality/*]
  publish: [robot/stop]
  watch: [alive/**]
planner:
  serve: [planner/plan, planner/select, pareto/**, planner/progress/**, planner/result/**, planner/selection/**]
  publish: [planner/progress/*, pareto/*, planner/request/*, planner/result/*, planner/selection/*, planner/refused/*,
            robot/trajectory]
  subscribe: [robot/status, robot/joint_states, scanner/quality/*]
  token: [alive/planner]
  watch: [alive/**]
robot:
  subscribe: [robot/trajectory, robot/stop]
  publish: [robot/joint_states, robot/status]
  serve: [robot/status]       # the current status, for a screen that starts late
  token: [alive/robot]
scanner:
  subscribe: [robot/trajectory, robot/joint_states]
  publish: [scanner/profile]
  token: [alive/scanner]
assembler:
  subscribe: [scanner/profile, robot/status, robot/trajectory]
  publish: [scanner/cloud/*, scanner/quality/*]
  token: [alive/assembler]
recorder:
  subscribe: ["**"]
  token: [alive/recorder]
  watch: [alive/**]
viewer:              # the live view (`scancell foxglove`) and other read-only screens: all of the cell, nothing else
  subscribe: ["**"]
  query: [pareto/**, planner/progress/**, planner/result/**, planner/selection/**, robot/status]   # the state now
  watch: [alive/**]
ros2:                # `scancell ros2` and the zenoh-bridge-ros2dds beside it (one account): the arm's states and
                     # trajectories in, their ROS 2 CDR out on the keys the bridge maps to ROS 2 topics
  subscribe: [robot/joint_states, robot/trajectory, "/{cell}/joint_states", "/{cell}/joint_trajectory"]
  publish: ["/{cell}/joint_states", "/{cell}/joint_trajectory"]
