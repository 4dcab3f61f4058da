# safety-forest: the scene of the safety-filter experiment (not in the paper).
#
# Everything but the obstacles is paper-obstacles (Table 4 starts, the paper
# square, leader p_0(t) = (3t, 3t, 40) m, the same gains and limits): the
# formation flies through a random dense forest of cylinders, spheres and
# boxes (`obstacles.dense`), a new forest in every Monte Carlo trial (drawn
# from the trial's scenario generator, so every method and every filter
# setting of a trial meets the same forest).  The experiment:
#
#   dpafsa sweep safety-forest --grid safety.filter=none,decentralized \
#       --methods dpaf-sa,hungarian-dp,static --trials 1000 --out runs/safety
#
# Potential fields alone brake too late at v_max = 8 m/s in some forests
# (braking distance v^2 / 2 a_max = 6.4 m against the 15 m obstacle band); the
# safety filter (`safety.filter`) guarantees the margins by construction.

name: safety-forest
description: The paper square (Table 4 starts, leader at (3, 3, 0) m/s) through a random dense forest of cylinders, spheres and boxes, a new forest in every Monte Carlo trial - the scene of the safety-filter experiment (not in the paper).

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

obstacles:                       # not in the paper: no listed obstacles, a random dense scene per trial
  spheres: []
  cylinders: []
  boxes: []
  dense:
    density_per_ha: 12.0         # our choice: ~39 obstacles in the 3.24 ha region (~13 across the 60 m wide band the square sweeps); at 6 / ha no method hit anything in 20 scenes, so the field alone would not be tested; sweep obstacles.dense.density_per_ha to see the trend
    region_min_m: [40, 40]       # our choice: the leader passes (40, 40) at 13 s and (220, 220) at 73 s, so the whole forest lies across its path
    region_max_m: [220, 220]
    z_range_m: [0, 80]           # as paper-obstacles: cylinders span the flight band (starts z 6..70), spheres and boxes are centred in it
    kind_weights: [0.5, 0.25, 0.25]  # our choice: cylinders : spheres : boxes
    size_range_m: [2, 5]         # the study's radii 2-5 m (box half-extents too)
    clearance_m: 8.0             # every start at least 8 m from every surface (as the study asks)
    gap_m: 3.0                   # our choice: bounding boxes 3 m apart, so passages remain
    seed: 0
    per_trial: true              # a new forest per trial, the same for every method and filter setting
    max_draws: 200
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
  obstacle_jitter_sigma_m: 0.0   # the forest itself is random per trial; no extra jitter
  max_redraws: 100

faults:
  vehicle_failures: []
