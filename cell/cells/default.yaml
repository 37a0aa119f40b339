# Default inspection cell: an EC66 on a table with a laser line profiler on its flange, scanning
# the built-in demo workpiece. World frame = robot base frame (DESIGN §3). Units: m, rad, kg, s.
cell_id: cell1
robot:
  description: ec66            # cell/robots/<description>.yaml
  X_WB:                         # robot base in world
    position: [0.0, 0.0, 0.0]
    quaternion: [0.0, 0.0, 0.0, 1.0]
  limits: vendor                # vendor | paper: default limits for planning when a task has none
  # The arm's controller. `scancell sim robot` is the simulated EC66 on Zenoh; `scancell robot ec66`
  # drives an Elite EC controller through its own protocol (`scancell sim robot --vendor-protocol`
  # serves that protocol from the simulated arm). Transparent transmission: a point every period_ms,
  # the controller's lookahead_ms and smoothness; stream_ahead_s of points kept in its buffer; the
  # link is lost after monitor_timeout_periods monitor periods (8 ms) without a packet.
  controller:
    kind: sim                   # sim | elite
    host: 192.168.1.200         # the controller's address (Elite's factory default)
    cmd_port: 8055              # JSON-RPC commands
    monitor_port: 8056          # the state stream, a packet every 8 ms
    period_ms: 8
    lookahead_ms: 200
    smoothness: 0.1
    stream_ahead_s: 0.5
    monitor_timeout_periods: 3

table:
  # Box, top face at top_z; the robot base stands on it (base_link vs table never checked).
  center_xy: [0.35, 0.2]
  size: [1.4, 1.2, 0.05]
  top_z: 0.0

workpiece:
  source: builtin:door_panel    # builtin:<name> or a path to an STL/PLY mesh (m)
  X_WP:                          # workpiece frame in world (its bottom face rests at z = 0)
    position: [0.5, 0.3, 0.0]
    quaternion: [0.0, 0.0, 0.0, 1.0]

# Extra static boxes {name, center: [x, y, z], size: [x, y, z]} in world. The clamp bridge holds the
# panel down across its middle and stands taller than the scanner's working height over the panel.
fixtures:
  - { name: clamp_bridge, center: [0.5, 0.3, 0.17], size: [0.04, 0.40, 0.34] }

scanner:
  mass_kg: 1.0
  # Scanner body in the flange frame (box), and tcp (measuring origin, +z along the laser) in the flange frame.
  X_FS:
    position: [0.0, 0.0, 0.0]
    quaternion: [0.0, 0.0, 0.0, 1.0]
  body_size: [0.09, 0.06, 0.13]
  body_center: [0.0, 0.0, 0.07]
  X_FT:
    position: [0.0, 0.0, 0.135]
    quaternion: [0.0, 0.0, 0.0, 1.0]
  profile_rate_hz: 200.0
  points_per_profile: 640
  fan_angle_deg: 30.0
  measuring_range_m: [0.10, 0.30]    # along tcp z
  standoff_m: 0.20                   # nominal scanning distance along tcp z
  noise:
    sigma_at_near_m: 0.00002
    sigma_at_far_m: 0.00008
    grazing_limit_deg: 70.0

collision:
  margin_m: 0.01                  # minimum clearance a published trajectory keeps

# Path planning and default optimisation for tasks (cell/config.py PlanningConfig documents each default).
planning:
  rrt_max_iterations: 500       # RRT* work per sampling box at most (machine-independent)
  rrt_converge_iterations: 200  # RRT* stops when its path has not shortened by
  rrt_converge_ratio: 0.02      #   this fraction for that many iterations
  rrt_time_budget_s: 5.0        # per transition, wall clock: an upper bound, normally never reached
  rrt_seed: 1                   # OMPL's sampling seed: the same task on the same cell plans the same path
  rrt_box_pads_rad: [0.4, 0.9, 1.6]
  rrt_range_rad: 0.3
  motion_resolution_rad: 0.03   # OMPL motion validation step; segments are then certified for all s
  planning_slack_m: 0.01        # RRT* keeps margin + slack from obstacles
  max_via_step_rad: 0.25        # transitions are densified to this joint step
  arm_state_max_age_s: 2.0      # the service plans from the arm's joint state when it is at most this old
  arm_rest_wait_s: 10           # while the arm moves, the service waits this long for it to rest
  start_tolerance_rad: 0.001    # a selection is refused when the arm is farther than this from the plan's start
  selection_lifetime_s: 300     # a signed selection expires at most this long after it is made
  trajectory_lifetime_s: 120    # the robot refuses to start a trajectory older than this
  clock_skew_s: 5               # the cell's clocks agree to this
  adapt_max_translation_m: 0.010  # a stored plan is adapted to the same part moved at most this far
  adapt_max_rotation_deg: 3.0     #   and turned at most this far (else the part is planned afresh)
  optimizer: { population: 40, generations: 50, seed: 1 }
