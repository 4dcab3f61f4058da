# paper-open: the obstacle-free simulation of Sec. 4.1 (paper Fig. 6, Table 3).
#
# Values marked "paper" are given in the paper (MODEL.md, Table 2 / Tables 3-4);
# values marked "not in the paper; our default" are choices we had to make
# (MODEL.md sec. 10), with the reason next to them.  Every key left out here
# takes the schema default of dpafsa/scenario/schema.py; `dump_scenario` (or
# `dpafsa scenario show --resolved`) prints the fully resolved file.
# Override any value on the command line: --set sim.t_end_s=20 --set run.seed=3

name: paper-open
description: Obstacle-free run of Sec. 4.1 - 8 UAVs from the Table 3 starts into the 60 m square, chain topology (Eq. 9), leader at (3, 3, 0) m/s.

run:
  method: dpaf-sa        # dpaf-sa | hungarian-dp | static | milp (dpafsa.methods.METHODS)
  field: null            # null = the method's own field (cotangent, Eq. 7); or classic (Eq. 6)
  seed: 0                # root of numpy SeedSequence (dpafsa/scenario/seeding.py)
  trial: null            # null = nominal scenario; an index = Monte Carlo trial (randomised)

vehicles:
  # paper, Table 3 (obstacle-free start) [m]
  initial_positions_m:
    - [20, -50, 20]
    - [70, -50, 40]
    - [-60, -10, 60]
    - [-60, -60, 20]
    - [-10, 70, 10]
    - [-60, 60, 50]
    - [80, 25, 60]
    - [30, 30, 70]
  initial_velocities_m_s: null   # not in the paper; our default: start at rest
  radius_m: 0.06                 # paper, Table 2: UAV radius r_o
  v_max_mps: 8.0                 # not in the paper; our default: a small multirotor cruise limit, ~2x the leader speed to catch up
  a_max_mps2: 5.0                # not in the paper; our default: ~0.5 g, a common multirotor limit

leader:
  kind: constant-velocity
  # not in the paper; our default.  Table 3's starts have centroid
  # (-3.75, 1.9, 41.25) m and z in 10..70 m, so the leader starts at the
  # origin at 40 m: the formation flies level at a sensible altitude and the
  # swarm needs no net climb.
  start_m: [0, 0, 40]
  velocity_mps: [3, 3, 0]        # paper, Sec. 4.1

formation:
  shape: paper-square            # paper, Sec. 4.1: 3x3 square of side 60 m without its centre (MODEL.md sec. 4)
  spacing_m: 10.0                # unused by paper-square
  slots_m: null
  n_slots: null                  # one slot per vehicle

topology:
  kind: chain                    # paper, Eq. 9: leader -> slot 1 -> slot 2 -> ... -> slot 8
  matrix: null
  pinned: null

allocation:
  period_s: 0.1                  # not in the paper; our default: reallocate every 5 control steps (10 Hz), cheap and smooth
  centre: method                 # paper, Eq. 4 for DPAF-SA (the dynamic virtual centre is the swarm centroid); for the baselines our choice from the text: hungarian-dp, milp and static pair UAVs with the leader's slots (docs/MODEL.md); reproduce reports both readings
  planar_centre: false           # not in the paper; our default: 3-D centroid (the argmin is the same for a planar formation)
  sa:
    t_initial: 500.0             # paper, Table 2: T_c
    cooling: 0.95                # paper, Table 2: annealing coefficient k
    inner_iterations: 100        # paper, Table 2: L_iter
    t_min: 1.0e-3                # not in the paper; our default (MODEL.md sec. 6): ~256 outer steps
    move_probabilities: [0.3333333333333333, 0.3333333333333333, 0.3333333333333334]  # not in the paper; swap/reverse/insert equally likely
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

# escape: local-minimum escape (used by dpaf-sa only), not in the paper; the
# defaults of dpafsa.control.escape.EscapeParams apply.  Nothing to escape here.

obstacles:                       # obstacle-free run
  spheres: []
  cylinders: []
  boxes: []

sim:
  dt_s: 0.02                     # not in the paper; our default: 50 Hz control and integration
  t_end_s: 60.0                  # not in the paper; our default: the paper's curves settle by ~22.5 s; 60 s leaves margin
  record_every: 1

safety:
  d_min_m: 1.0                   # paper, Table 2: minimum separation d_min

metrics:
  eps_m: 1.0                     # not in the paper; our default: converged when every slot error < 1 m

randomisation:                   # Monte Carlo trials only (run.trial set); not in the paper
  initial_position_sigma_m: 2.0  # our default: 2 m Gaussian noise per axis on each start (GNSS-scale scatter)
  obstacle_jitter_sigma_m: 0.0   # no obstacles here
  max_redraws: 100

faults:
  vehicle_failures: []           # e.g. [{vehicle: 3, t_s: 30.0}] to lose vehicle 3 at 30 s
