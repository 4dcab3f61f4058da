# paper-obstacles: the obstacle-laden simulation of Sec. 4.1 (paper Fig. 7, Table 4).
#
# The paper gives the Table 4 starts and says the swarm avoids obstacles at
# about t = 20-40 s and 60-80 s, but gives no obstacle geometry (MODEL.md
# sec. 10).  The field below is ours ("not in the paper; our default"),
# built so that those two avoidance phases happen.  Everything else is as in
# paper-open (a test keeps the shared sections identical).  Keys left out take
# the schema defaults (dpafsa/scenario/schema.py); `dump_scenario` prints all.
#
# Geometry.  The leader flies p_0(t) = (3t, 3t, 40) m; slot j is at
# p_0(t) + c_j (paper square, MODEL.md sec. 4; slot numbers 1..8 are the
# paper's, code indices are 0..7).  Moving along (1, 1, 0)/sqrt(2), the slots
# use five parallel lanes, at signed lateral offset (c_y - c_x)/sqrt(2):
#   lane +42.4 m: slot 8          lane +21.2 m: slots 1, 7 (7 trails 1 by 10 s)
#   lane   0   : slots 2, 6 (6 trails 2 by 20 s)
#   lane -21.2 m: slots 3, 5 (5 trails 3 by 10 s)    lane -42.4 m: slot 4
# Each obstacle is centred on a lane, at the point a slot reaches at a chosen
# time, i.e. at p_0(t) + c_j.  Lanes are 21.2 m apart, so an obstacle of
# radius <= 7 m leaves >= 14 m to the neighbouring lanes (> R_obs = 10 m):
# only the listed slots feel it.  The slot passes through the obstacle's
# centre, so it must be avoided, not grazed.  (Checked numerically in
# tests/test_scenario.py: no other slot path comes within 10 m.)
#
#   obstacle        kind      where (m)                              blocks slot (time s)
#   spheres[0]      sphere    c (84, 114, 40), r 7      = p0(28)+c1   1 (28), 7 (38)
#   spheres[1]      sphere    c (90, 90, 40),  r 6      = p0(20)+c2   2 (20), 6 (40)
#   cylinders[0]    cylinder  axis (105, 75), r 6, z 0..80 = p0(25)+c3   3 (25), 5 (35)
#   cylinders[1]    cylinder  axis (66, 96),  r 6, z 0..80 = p0(22)+c1   1 (22), 7 (32)
#   boxes[0]        box       [130,140]x[70,80]x[0,60]  = p0(35)+c4   4 (35)
#   --- cluster 2, t = 60-80 s ---
#   boxes[1]        box       [234,246]x[174,186]x[0,60] = p0(70)+c4   4 (70)
#   cylinders[4]    cylinder  axis (210, 180), r 6, z 0..80 = p0(60)+c3   3 (60), 5 (70)
#   cylinders[2]    cylinder  axis (210, 210), r 6, z 0..80 = p0(60)+c2   2 (60), 6 (80)
#   spheres[2]      sphere    c (186, 216, 40), r 6     = p0(62)+c1   1 (62), 7 (72)
#   cylinders[3]    cylinder  axis (186, 246), r 7, z 0..80 = p0(72)+c8   8 (72)
#
# Cluster 1 (t = 20-40 s) blocks slots 1-7, cluster 2 (t = 60-80 s) all eight.
# Cylinders (z 0..80 m) and boxes (up to 60 m) span the flight altitude of
# 40 m, so they must be passed sideways; the spheres (centred at 40 m) can be
# passed sideways, over or under.

name: paper-obstacles
description: Obstacle-laden run of Sec. 4.1 - 8 UAVs from the Table 4 starts, two obstacle clusters (spheres, cylinders, boxes) met at t = 20-40 s and 60-80 s.

run:
  method: dpaf-sa
  field: null            # null = the method's field (cotangent, Eq. 7)
  seed: 0
  trial: null

vehicles:
  # paper, Table 4 (obstacle-laden start) [m]
  initial_positions_m:
    - [0, 30, 20]
    - [-30, 30, 40]
    - [-30, 0, 60]
    - [-30, 30, 20]
    - [0, 30, 10]
    - [30, -30, 50]
    - [30, 0, 6]
    - [30, 30, 70]
  initial_velocities_m_s: null   # not in the paper; our default: start at rest
  radius_m: 0.06                 # paper, Table 2
  v_max_mps: 10.0                # not in the paper; our default (as paper-open)
  a_max_mps2: 5.0                # not in the paper; our default (as paper-open)

leader:
  kind: constant-velocity
  start_m: [0, 0, 40]            # not in the paper; our default: Table 4's starts sit around the slots of a leader at the origin, z 6..70 m
  velocity_mps: [3, 3, 0]        # paper, Sec. 4.1

formation:
  shape: paper-square            # paper, Sec. 4.1
  spacing_m: 10.0
  slots_m: null
  n_slots: null

topology:
  kind: chain                    # paper, Eq. 9
  matrix: null
  pinned: null

allocation:
  period_s: 0.1                  # not in the paper; our default (as paper-open)
  centre: centroid               # paper, Eq. 4
  planar_centre: false           # not in the paper; our default: 3-D centroid
  sa:
    t_initial: 500.0             # paper, Table 2
    cooling: 0.95                # paper, Table 2
    inner_iterations: 100        # paper, Table 2
    t_min: 1.0e-3                # not in the paper; our default
    move_probabilities: [0.3333333333333333, 0.3333333333333333, 0.3333333333333334]  # not in the paper; our default
  # milp: the MILP baseline's options (horizon_steps, plan_dt_s, time_limit_s,
  # mip_rel_gap, ...) keep the defaults of dpafsa.allocation.milp.MilpParams;
  # not in the paper (ref. [18] gives no horizon); override e.g. --set allocation.milp.horizon_steps=20

field:
  influence_uav_m: 5.0           # not in the paper; our default (as paper-open)
  influence_obs_m: 10.0          # not in the paper; our default (as paper-open)
  classic:
    k_r: 50.0                    # not in the paper; our default
  cotangent:
    k: 1.0                       # not in the paper; our default

# control (Eq. 8 gains) and escape: schema defaults, see paper-open.yaml.

obstacles:                       # not in the paper; our layout (table above)
  spheres:
    - {centre_m: [84, 114, 40], radius_m: 7}     # slots 1 @28 s, 7 @38 s
    - {centre_m: [90, 90, 40], radius_m: 6}      # slots 2 @20 s, 6 @40 s
    - {centre_m: [186, 216, 40], radius_m: 6}    # slots 1 @62 s, 7 @72 s
  cylinders:
    - {centre_m: [105, 75], radius_m: 6, z_min_m: 0, z_max_m: 80}    # slots 3 @25 s, 5 @35 s
    - {centre_m: [66, 96], radius_m: 6, z_min_m: 0, z_max_m: 80}     # slots 1 @22 s, 7 @32 s
    - {centre_m: [210, 210], radius_m: 6, z_min_m: 0, z_max_m: 80}   # slots 2 @60 s, 6 @80 s
    - {centre_m: [186, 246], radius_m: 7, z_min_m: 0, z_max_m: 80}   # slot 8 @72 s
    - {centre_m: [210, 180], radius_m: 6, z_min_m: 0, z_max_m: 80}   # slots 3 @60 s, 5 @70 s
  boxes:
    - {min_m: [130, 70, 0], max_m: [140, 80, 60]}     # slot 4 @35 s
    - {min_m: [234, 174, 0], max_m: [246, 186, 60]}   # slot 4 @70 s

sim:
  dt_s: 0.02                     # not in the paper; our default (as paper-open)
  t_end_s: 100.0                 # not in the paper; our default: the paper's error curves settle by ~85-88 s
  record_every: 1

safety:
  d_min_m: 1.0                   # paper, Table 2

metrics:
  eps_m: 1.0                     # not in the paper; our default

randomisation:                   # Monte Carlo trials only; not in the paper
  initial_position_sigma_m: 2.0  # our default (as paper-open)
  obstacle_jitter_sigma_m: 0.0   # our default: fixed obstacles, so trials differ only in the starts; try 2.0 for a harder set
  max_redraws: 100

faults:
  vehicle_failures: []
