# The seed paper's reference experiment (../shared/seed/000_b2eca10687beba16.txt): its inputs and
# its reported results, for reproduction and golden tests. Angles in rad unless a key says otherwise.
via_points_rad:   # Table 2, nodes 1-13, joint1..joint6 (controller convention)
  - [1.3840, -1.0507, 0.6405, -1.2793, 1.6493, 0.0506]
  - [1.1118, -1.0331, 0.6417, -1.3247, 1.7313, 0.1993]
  - [1.0132, -1.1058, 0.5884, -1.1677, 1.9146, 0.0352]
  - [0.8016, -1.2078, 0.5614, -1.0210, 1.9729, 0.1052]
  - [0.7102, -1.1540, 0.6475, -0.8477, 2.1802, 0.1698]
  - [0.49035, -1.2337, 0.4708, -0.6496, 2.1555, 0.0064]
  - [0.1477, -1.4881, 0.3355, -0.5948, 2.0083, -0.1353]
  - [0.0544, -1.4903, 0.2705, -0.5592, 1.7672, 0.0276]
  - [-0.0405, -1.5492, 0.0876, -0.5059, 1.6770, 0.1031]
  - [-0.1625, -1.4811, 0.3320, -0.7340, 1.7123, 0.0868]
  - [-0.1903, -1.3265, 0.5831, -0.9949, 1.6491, 0.0730]
  - [-0.2333, -1.1043, 0.9517, -1.3523, 1.5455, 0.0625]
  - [-0.2356, -1.0751, 0.9913, -1.4190, 1.5463, 0.0506]

# Segment-duration bounds for the reproduction. The paper does not state them; its reported vectors
# lie in [1.0, 4.0] s and its weighted results hit 3 and 4 s. We keep its upper bound (4 s) and let
# the lower bound go down to what the limits allow, so the front can reach the time-optimal timing.
bounds_s: [0.1, 4.0]

nsga2: { population: 50, generations: 200, crossover: 0.8, mutation: 0.05 }
gwo: { agents: 10, iterations: 10 }

# Fig. 6(b) text: the duration vectors of points A, B, C and the values it states for them.
points:
  A: { durations_s: [1.8, 1.07, 1.35, 1.05, 1.1, 1.3, 1, 1.1, 1.5, 1.04, 1.5, 1.05],
       time_s: 14.86, jerk_deg_s3: 47.9384, energy_j: 616.215 }
  B: { durations_s: [2.5, 1.07, 1.35, 1.42, 1, 1.5, 1, 1.1, 1.5, 2.93, 3.5, 1.05],
       time_s: 20.03, jerk_deg_s3: 30.392, energy_j: 244.286 }
  C: { durations_s: [3, 3, 2.55, 2.81, 2.7, 2.5, 2, 2.6, 4, 2.93, 4, 2.7],
       time_s: 34.79, jerk_deg_s3: 3.29715, energy_j: 68.8839 }

table3:   # weighted method (GWO): weights, the durations it prints (elided in the paper), fitness
  - { weights: [0.1, 0.6, 0.3], durations_s_printed: "[2.8469, 2.2046, ..., 2.6049, 3, 2.6698]", fitness: 30.3455 }
  - { weights: [0.7, 0.2, 0.1], durations_s_printed: "[3, 1.6978, 1.4588, ..., 2.8231, 2.1931]", fitness: 30.7623 }
  - { weights: [0.2, 0.3, 0.5], durations_s_printed: "[2.7368, 2.1182, ..., 2.7263, 3, 1.9991]", fitness: 49.4081 }
table4:   # front points of Fig. 6(a), 180 generations
  a: { time_s: 14.88, energy_j: 593.991, jerk_deg_s3: 52.215 }
  b: { time_s: 20.69, energy_j: 204.475, jerk_deg_s3: 23.3562 }
  c: { time_s: 34.13, energy_j: 71.0959, jerk_deg_s3: 3.43962 }
table5:   # front points of Fig. 6(b), 200 generations
  A: { time_s: 14.86, energy_j: 674.299, jerk_deg_s3: 47.9384 }
  B: { time_s: 19.92, energy_j: 211.866, jerk_deg_s3: 23.3562 }
  C: { time_s: 34.79, energy_j: 68.8839, jerk_deg_s3: 3.29715 }

# Beyond one quintic per segment (scancell paper --free-knots K, benchmarks/bench_knots.py): K free
# knots in every segment whose tightest limit is at `binding` of it or more at the time-optimal anchor
# (0: every segment; freeing the slack ones too lets time move between segments). The reference is a
# direct-collocation optimum through the same via-points under the same limits (issue 13's figure;
# not a figure of the paper).
free_knots: { per_segment: 3, binding: 0.0, collocation_reference_s: 10.36 }
