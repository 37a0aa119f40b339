# Elite EC66 robot description, written by scancell from ../shared/ec66/ec66_facts.yaml.
# Units: m, rad, kg, s, N·m. The URDF (cell/robots/ec66.urdf) is generated from this file
# by cell.description; edit numbers here, never in the URDF.
name: ec66
base_link: base_link
flange_link: link6

# Vendor joint chain: child frame at xyz, then fixed-axis roll-pitch-yaw, revolute about its own z.
# The vendor file rounds pi/2 and pi to 1.5708 and 3.1416; exact values are used here so that the
# shoulder/elbow/wrist-1 axes are exactly parallel and the analytic IK is exact (see note in README).
joints:
  - { name: joint1, parent: base_link, child: link1, xyz: [0, 0, 0.096],     rpy: [0, 0, pi] }
  - { name: joint2, parent: link1,     child: link2, xyz: [0, 0, 0],         rpy: [pi/2, -pi/2, 0] }
  - { name: joint3, parent: link2,     child: link3, xyz: [0, 0.418, 0],     rpy: [0, 0, pi/2] }
  - { name: joint4, parent: link3,     child: link4, xyz: [0.398, 0, 0.122], rpy: [0, 0, 0] }
  - { name: joint5, parent: link4,     child: link5, xyz: [0, 0.098, 0],     rpy: [pi/2, 0, -pi] }
  - { name: joint6, parent: link5,     child: link6, xyz: [0, -0.089, 0],    rpy: [-pi/2, 0, pi] }

home_q: [0.0, -1.5708, 1.5708, 0.0, 0.0, 0.0]

# Vendor CAD inertias (CAUTION: ~10 kg moving vs ~17.5 kg quoted for the real arm).
# com in link frame; inertia about the COM in link axes [ixx, iyy, izz, ixy, ixz, iyz].
links:
  base_link: { mass: 0.41542, com: [0.00039768, 8.0247e-10, 0.012605],   inertia: [0.00054632, 0.00053741, 0.0010336, -4.5067e-09, 5.9528e-07, -3.5275e-10] }
  link1:     { mass: 1.7827,  com: [3.9336e-06, -0.0082614, 0.0028405],  inertia: [0.0031691, 0.0029334, 0.0035086, -1.2175e-07, -2.8349e-08, 0.00037927] }
  link2:     { mass: 4.8843,  com: [-2.17e-06, 0.17637, 0.13932],        inertia: [0.022101, 0.0066105, 0.022526, -1.0832e-07, -1.2727e-07, -0.00021178] }
  link3:     { mass: 2.1495,  com: [0.20069, -7.9845e-06, 0.028008],     inertia: [0.0015747, 0.0091566, 0.0091573, -2.8912e-08, 7.3471e-05, -1.4815e-07] }
  link4:     { mass: 0.53436, com: [-5.2274e-07, -0.00070291, -0.006006], inertia: [0.00041486, 0.0004403, 0.00037669, -4.7177e-09, -1.1841e-09, -5.8283e-05] }
  link5:     { mass: 0.53436, com: [5.2283e-07, 0.00070291, -0.006006],  inertia: [0.00041486, 0.0004403, 0.00037669, -4.6787e-09, 1.1524e-09, 5.8283e-05] }
  link6:     { mass: 0.16488, com: [-1.7556e-08, -0.00045052, -0.021169], inertia: [7.7869e-05, 7.757e-05, 0.00011744, -3.3531e-10, 1.915e-10, -7.8331e-08] }

# Limits of the real arm (vendor description). Effort limits there are an unverified template.
limits:
  position_rad: [[-6.2832, 6.2832], [-6.2832, 6.2832], [-2.7925, 2.7925], [-6.2832, 6.2832], [-6.2832, 6.2832], [-6.2832, 6.2832]]
  velocity_rad_s: [2.61993, 2.61993, 3.31613, 4.53786, 4.53786, 4.53786]
  effort_nm: [150, 150, 150, 28, 28, 28]
  # Not in the vendor description; chosen conservatively for a cobot of this class.
  acceleration_rad_s2: [10.0, 10.0, 10.0, 15.0, 15.0, 15.0]
  jerk_rad_s3: [100.0, 100.0, 100.0, 150.0, 150.0, 150.0]

# Drive figures for the 'motor' energy model (service/energy.py). ASSUMED values typical of
# harmonic-drive cobot joints of this size, not vendor data: swap them when measured.
motor_model:
  gear_ratio: [101, 101, 101, 101, 101, 101]
  torque_constant_nm_a: [0.13, 0.13, 0.13, 0.07, 0.07, 0.07]
  winding_resistance_ohm: [0.4, 0.4, 0.4, 1.2, 1.2, 1.2]
  coulomb_friction_nm: [3.0, 3.0, 2.0, 0.8, 0.8, 0.8]
  viscous_friction_nms: [2.0, 2.0, 1.5, 0.5, 0.5, 0.5]
  regeneration_efficiency: 0.0     # braking power burnt in the drives' resistor, none fed back

# The seed paper's experiment limits (Table 1), in degrees as printed, same for all joints.
limits_paper:
  position_range_deg: [360, 270, 270, 270, 270, 360]
  velocity_deg_s: [100, 100, 100, 100, 100, 100]
  acceleration_deg_s2: [800, 800, 800, 800, 800, 800]
  jerk_deg_s3: [60, 60, 60, 60, 60, 60]

# The paper's standard DH table (Table 1): [alpha_rad, a_m, d_m]; controller q -> DH theta map.
dh_paper:
  rows: [[-pi/2, 0.0, 0.0955], [0, -0.418, 0.0], [pi, -0.398, 0.0], [pi/2, 0.0, -0.122], [-pi/2, 0.0, 0.098], [0, 0.0, 0.089]]
  offset_rad: [0, pi, 0, pi, 0, 0]
  sign: [1, 1, 1, -1, 1, 1]

# DH table the analytic IK solves; equals the joint chain above exactly (checked at load time).
# It is the paper's table with d1 = 0.096 (the vendor value).
dh_ik:
  rows: [[-pi/2, 0.0, 0.096], [0, -0.418, 0.0], [pi, -0.398, 0.0], [pi/2, 0.0, -0.122], [-pi/2, 0.0, 0.098], [0, 0.0, 0.089]]
  offset_rad: [0, pi, 0, pi, 0, 0]
  sign: [1, 1, 1, -1, 1, 1]

# The analytic IK's numerical rules (cell/kinematics.py: the numpy reference and the compiled solver
# both read them). The wrist angle is computed exactly near q5 = 0, so a tiny |sin q5| marks the
# singularity; the boundary slack covers rounding at the shoulder offset and at full elbow stretch.
ik_rules:
  singular_sin: 1.0e-12     # |sin q5| below this: wrist singular, q6 takes the reference's value
  boundary: 1.0e-12         # slack of the shoulder-offset (m) and elbow-reach (cosine) tests
  range_slack_rad: 1.0e-12  # slack of the joint ranges
  pose_tol: 1.0e-9          # a branch counts when its FK reproduces the pose to this (m and rad)
  tie_rad: 1.0e-6           # branches this close in distance to the reference are tied: ordered by slot
                            # (at a wrist singularity or a stretched elbow two branches coincide, to 1e-8
                            # at the elbow, and each solver's last bits, which differ between CPUs,
                            # would order them)

# Collision capsules in link frames: segment p0-p1, radius; sized to the EC66 housings (reach 0.914 m).
# base: pedestal; link1: shoulder housing along joint-2 axis; link2: upper arm; link3: elbow housing
# and forearm (offset 0.122 along the joint axis); link4/link5: wrist-1/wrist-2 housings; link6: flange.
collision:
  base_link: [{ p0: [0, 0, 0.0],   p1: [0, 0, 0.07],      radius: 0.075 }]
  link1:     [{ p0: [0, 0.06, 0],  p1: [0, -0.06, 0],     radius: 0.065 }]
  link2:     [{ p0: [0, 0.07, 0],  p1: [0, 0.418, 0],     radius: 0.055 }]
  link3:     [{ p0: [0, 0, 0],     p1: [0, 0, 0.122],     radius: 0.055 },
              { p0: [0, 0, 0.122], p1: [0.36, 0, 0.122],  radius: 0.045 }]
  link4:     [{ p0: [0, 0, -0.04], p1: [0, 0, 0.04],      radius: 0.045 }]
  link5:     [{ p0: [0, 0, -0.04], p1: [0, 0, 0.04],      radius: 0.045 },
              { p0: [0, 0, 0],     p1: [0, -0.06, 0],     radius: 0.04 }]
  link6:     [{ p0: [0, 0, -0.02], p1: [0, 0, 0.0],       radius: 0.035 }]

# Links that do not move relative to the mounting surface (never checked against the table).
static_links: [base_link, link1]

# Pairs never checked for self-collision (adjacent or never in contact), from the vendor setup,
# plus the scanner against the two links it is mounted next to.
self_collision_ignored:
  - [base_link, link1]
  - [base_link, link2]
  - [link1, link2]
  - [link1, link4]
  - [link2, link3]
  - [link3, link4]
  - [link3, link5]
  - [link4, link5]
  - [link4, link6]
  - [link5, link6]
  - [scanner, link6]
  - [scanner, link5]
