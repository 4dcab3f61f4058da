# paper-obstacles-short: paper-obstacles (paper Fig. 7, Table 4) cut to its first
# obstacle cluster.  Not in the paper; a reading option (docs/MODEL.md sec. 18).
#
# Why.  The paper's Table 5 gives T_Conv = 39.785 s for DPAF-SA (37.750 s for
# Hungarian-DP) over 30 Monte Carlo trials, while its own single obstacle run
# (Fig. 7) settles only at 75-88 s, after the second avoidance phase at
# 60-80 s: a Monte Carlo on the Fig. 7 course cannot give a mean T_Conv of
# ~40 s.  This is a shorter course, meant to converge within Table 5's times:
# the formation meets only the first cluster (t = 20-40 s) and the run ends at
# 60 s.  Everything else is paper-obstacles' (a test keeps the shared sections
# identical and checks that these obstacles are its first three).  Keys left
# out take the schema defaults (dpafsa/scenario/schema.py); `dump_scenario`
# prints all.
#
# Measured on our reconstruction (defaults otherwise): the cluster disturbs the
# formation until ~50 s (slot 6 passes cylinders[0] at 40 s) and the nominal
# dpaf-sa run reaches E <= eps = 1 m only at 65.4 s, after this file's t_end
# (so its T_Conv here is undefined); of Monte Carlo trials 0-9, 6 converge by
# 60 s (T_Conv 48.7-59.6 s), the other 4 at 61-74 s (seen with t_end 120 s);
# hungarian-dp alike (to 0.1 s).  So even this course does not give Table 5's
# ~40 s with our gains and obstacles.
#
# Geometry: as paper-obstacles (the leader flies p_0(t) = (3t, 3t, 40) m; slot
# j is at p_0(t) + c_j; each obstacle sits 4 m beside the point a slot reaches
# at the time given), with cluster 1 only:
#
#   obstacle       kind      where (m)                                   blocks slot (time s)   grazes (< R_obs = 15 m)
#   cylinders[0]   cylinder  axis (92.8, 87.2), r 6, z 0..80  ~ p0(20)+c2   2 (20), 6 (40)         3, 5 (~11 m)
#   spheres[0]     sphere    c (117.2, 62.8, 40), r 7          ~ p0(30)+c4   4 (30)                 3, 5 (~10 m)
#   boxes[0]       box       [77.8 +- 5, 132.2 +- 5] x [0, 60]  ~ p0(35)+c8   8 (35)                 1, 7 (~10 m)
#
# (tests/test_scenario.py recomputes this table from the file.)

name: paper-obstacles-short
description: paper-obstacles with only its first obstacle cluster (t = 20-40 s) and t_end 60 s - a shorter course for a Monte Carlo meant to converge within Table 5's times (the paper's Table 5 T_Conv is ~39.8 s, its Fig. 7 single run settles at 75-88 s).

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

obstacles:                       # not in the paper; our layout (table above): paper-obstacles' first cluster
  spheres:
    - {centre_m: [117.17, 62.83, 40], radius_m: 7}     # slot 4 @30 s
  cylinders:
    - {centre_m: [92.83, 87.17], radius_m: 6, z_min_m: 0, z_max_m: 80}   # slots 2 @20 s, 6 @40 s
  boxes:
    - {min_m: [72.83, 127.17, 0], max_m: [82.83, 137.17, 60]}      # slot 8 @35 s

sim:
  dt_s: 0.02                     # not in the paper; our default (as paper-open)
  t_end_s: 60.0                  # not in the paper; our default: 20 s after the first cluster (the paper's Table 5 T_Conv is ~39.8 s)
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
