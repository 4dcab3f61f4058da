# paper-obstacles-noisy: paper-obstacles seen through a small multirotor's
# estimator and radio (not in the paper).
#
# Everything is paper-obstacles (a test keeps every other section identical);
# only the `sensing` section at the end differs: the controller and the
# allocation see measured positions and velocities (white noise, a slow
# GPS-like bias, 30 Hz held measurements) and neighbours' states arrive
# 100 ms late or not at all; the metrics use the true state.  Each value says
# where it comes from.  The values are chosen from the hardware, not tuned
# toward any result; sweeps override them (--set sensing.position_sigma_m=1).
#
# For the geometry, the obstacle field and its table see paper-obstacles.yaml.

name: paper-obstacles-noisy
description: paper-obstacles with sensing and communication of a small GPS multirotor - 0.5 m white position noise, 0.3 m slow bias, 30 Hz measurements, 100 ms neighbour latency, 2 % loss.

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
  centre: centroid               # paper, Eq. 4; our choice: every method on the centroid (not paper-obstacles' per-method reading), so the allocation study compares allocators on one cost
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

sensing:                         # not in the paper; sources per line
  position_sigma_m: 0.5          # PX4 EKF2_GPS_P_NOISE default (0.5 m, the GPS position noise EKF2 assumes); also the default of `hil sim --gps-sigma`
  velocity_sigma_mps: 0.1        # u-blox M8/M9 datasheets: velocity accuracy 0.05 m/s (50 %), sigma ~0.07 m/s; rounded up for vibration and estimator lag (EKF2_GPS_V_NOISE, a floor, is 0.3 m/s)
  vertical_scale: 1.5            # PX4 EKF2 takes 1.5x the horizontal GPS noise vertically (VDOP > HDOP); the HIL simulator's GPS_RAW_INT too
  bias_sigma_m: 0.3              # our choice: the part of the GNSS error that differs between nearby receivers. u-blox NEO-M9N's 1.5 m CEP (~1.27 m per axis; M8N 2.5 m) is mostly common-mode (satellite orbit and clock, ionosphere, troposphere), shared by the whole swarm and the mission frame it flies in, so the formation cannot see it; receiver noise and multipath remain. With 1.0 m, all of it independent, E(t) never reached eps = 1 m within 120 s (T_Conv undefined; measured on a prototype run with own-state noise, hungarian-dp and consistent-dp)
  bias_tau_s: 100.0              # our choice: GPS position errors wander over minutes (first-order Gauss-Markov), so within the 120 s run each offset drifts slowly
  measurement_rate_hz: 30.0      # PX4's onboard-link LOCAL_POSITION_NED rate, also the HIL simulator's default (hil/vehicle_sim.py DEFAULT_RATES_HZ)
  neighbour_latency_s: 0.1       # our choice: one telemetry/mesh radio hop (EKF2_GPS_DELAY, the receiver's own lag, is 0.11 s); the allocation study's 100 ms cell
  neighbour_loss: 0.02           # our choice: a healthy radio link (a few percent of MAVLink packets lost)
  neighbour_compensation: none   # our choice: received states used as they are (each lags |v_0| x 0.1 s); extrapolate predicts them by their age (docs/MODEL.md sec. 15; docs/sensing.md: with it 29-30 of 30 trials converge, as at 0 ms)
