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
# Each obstacle sits near a lane, at the point a slot reaches at a chosen
# time (p_0(t) + c_j), moved 4 m sideways (perpendicular to the flight
# direction), so the slot path still passes through the obstacle but not
# through its centre: the UAV must avoid it, and the field deflects it to one
# side instead of holding it at the symmetric point in front (that pure
# local-minimum case is what the apf-trap scenario is for).  Six obstacles,
# three per cluster, each blocking one lane:
#
#   obstacle       kind      where (m)                                   blocks slot (time s)   grazes (< R_obs = 15 m)
#   cylinders[0]   cylinder  axis (92.8, 87.2), r 6, z 0..80  ~ p0(20)+c2   2 (20), 6 (40)         3, 5 (~11 m)
#   spheres[0]     sphere    c (117.2, 62.8, 40), r 7          ~ p0(30)+c4   4 (30)                 3, 5 (~10 m)
#   boxes[0]       box       [77.8 +- 5, 132.2 +- 5] x [0, 60]  ~ p0(35)+c8   8 (35)                 1, 7 (~10 m)
#   --- cluster 2 ---
#   spheres[1]     sphere    c (212.8, 207.2, 40), r 7         ~ p0(60)+c2   2 (60), 6 (80)         3, 5 (~10 m)
#   cylinders[1]   cylinder  axis (192.2, 227.8), r 6          ~ p0(65)+c1   1 (65), 7 (75)         8 (~11 m)
#   boxes[1]       box       [242.8 +- 6, 207.2 +- 6] x [0, 60] ~ p0(70)+c3   3 (70), 5 (80)         4 (~9 m)
#
# (tests/test_scenario.py recomputes this table from the file.)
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
  v_max_mps: 8.0                 # not in the paper; our default: a small multirotor cruise limit, ~2x the leader speed to catch up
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
  centre: method                 # as paper-open: DPAF-SA on the centroid (paper, Eq. 4), hungarian-dp on the leader's slots (our choice from the text, docs/MODEL.md)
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
  influence_uav_m: 8.0           # not in the paper; our default: R_o between UAVs, > braking distance 6.4 m, well below the 30 m slot spacing
  influence_obs_m: 15.0          # not in the paper; our default: R_o to obstacles, > 2x braking distance (v_max^2/2a_max = 6.4 m)
  classic:
    k_r: 1000.0                  # not in the paper; our default: Eq. 6 gain, equal to the Eq. 7 force at mid-band (7.5 m) for obstacles
  cotangent:
    k: 5.0                      # not in the paper; our default: Eq. 7 gain (k_u3 k pi / (2 w) = 1 m/s^2 at the band edge)

control:
  # not in the paper (MODEL.md sec. 10); our defaults.  k_u2 = 2 sqrt(k_u1)
  # (critically damped slot-error dynamics e'' = -k_u1 e - k_u2 e'; also
  # k_u2^2 >= 2 k_u1, so the Eq. 9 chain does not amplify errors down the
  # string).  k_u3 scales the field so that it wins against the (saturated)
  # formation pull within the braking distance v_max^2 / (2 a_max) = 6.4 m.
  k_u1: 0.5
  k_u2: 1.4
  k_u3: 3.0
  saturate_consensus: true       # not in the paper; see docs/model-in-code.md, "Saturated position terms"

obstacles:                       # not in the paper; our layout (table above)
  spheres:
    - {centre_m: [117.17, 62.83, 40], radius_m: 7}     # slot 4 @30 s
    - {centre_m: [212.83, 207.17, 40], radius_m: 7}    # slots 2 @60 s, 6 @80 s
  cylinders:
    - {centre_m: [92.83, 87.17], radius_m: 6, z_min_m: 0, z_max_m: 80}   # slots 2 @20 s, 6 @40 s
    - {centre_m: [192.17, 227.83], radius_m: 6, z_min_m: 0, z_max_m: 80}   # slots 1 @65 s, 7 @75 s
  boxes:
    - {min_m: [72.83, 127.17, 0], max_m: [82.83, 137.17, 60]}      # slot 8 @35 s
    - {min_m: [236.83, 201.17, 0], max_m: [248.83, 213.17, 60]}    # slot 3 @70 s

sim:
  dt_s: 0.02                     # not in the paper; our default (as paper-open)
  t_end_s: 120.0                 # not in the paper; our default: the paper's error curves settle by ~85-88 s; ours need ~105 s
  record_every: 1

safety:
  d_min_m: 1.0                   # paper, Table 2

metrics:
  eps_m: 1.0                     # not in the paper; our default

randomisation:                   # Monte Carlo trials only; not in the paper
  initial_position_sigma_m: 2.0  # our default (as paper-open)
  obstacle_jitter_sigma_m: 3.0   # our default: horizontal obstacle-position noise per trial (an uncertain map); with fixed obstacles the 2 m start noise decays long before the obstacles and all 30 trials give the same metrics to 1e-15
  max_redraws: 100

faults:
  vehicle_failures: []
