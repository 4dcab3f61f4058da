# apf-trap: a potential-field local minimum (not in the paper; our test case
# for the "SA probabilistic jump" escape of MODEL.md sec. 9).
#
# Three UAVs start 30 m in front of a flat wall and their slots are 20 m
# behind it, straight across:
#
#        y (m)
#         20   o     o     o        slots: leader (0, 20, 40) + (-10|0|10, 0, 0), leader at rest
#          1  ===================   wall (box) x -20..20, y -1..1, z 20..60: 40 m wide, 40 m tall, 2 m thick
#         -1  ===================
#        -30   *     *     *        starts (-10|0|10, -30, 40)
#            -10     0    10    x (m)
#
# Every start-to-slot line hits the wall face at right angles, 10 m or more
# from the nearest edge (x = +-20 m; top z = 60 m and bottom z = 20 m are
# 20 m from the flight altitude).  On a flat face the repulsion of either
# field (Eq. 6 or Eq. 7) is exactly normal to the face and the attraction of
# Eq. 8 points straight at the slot, so the tangential force is zero: each
# UAV comes to rest in front of the wall, where k_u3 F balances k_u1 |x_i|
# (about 2-3 m from the face), and stays there.  That is the local minimum.
# hungarian-dp and static (no escape) stall; dpaf-sa's escape (MODEL.md
# sec. 9) has to take the UAVs around an edge.  The slots are 10 m
# apart (> R_uav = 5 m), so the UAVs do not push one another sideways.

name: apf-trap
description: Potential-field local minimum - 3 UAVs in front of a 40 m x 40 m flat wall, slots straight behind it; stalls without escape.

run:
  method: dpaf-sa
  field: null            # try --field classic: the traditional field (Eq. 6) stalls the same way
  seed: 0
  trial: null

vehicles:
  initial_positions_m:           # not in the paper; our layout: 30 m in front of the wall, on the slot lines
    - [-10, -30, 40]
    - [0, -30, 40]
    - [10, -30, 40]
  initial_velocities_m_s: null
  radius_m: 0.06                 # paper, Table 2
  v_max_mps: 8.0                 # not in the paper; our default: a small multirotor cruise limit, ~2x the leader speed to catch up
  a_max_mps2: 5.0                # not in the paper; our default (as paper-open)

leader:
  kind: constant-velocity
  start_m: [0, 20, 40]           # 20 m behind the wall, at the wall's mid-height
  velocity_mps: [0, 0, 0]        # stationary: the trap must not be undone by the leader moving on

formation:
  shape: line                    # slots along x, centred on the leader
  spacing_m: 10.0                # > R_uav, see above
  slots_m: null
  n_slots: null

topology:
  kind: all-pinned               # every slot sees the leader: the attraction points straight at each slot
  matrix: null
  pinned: null

allocation:
  period_s: 0.1                  # as paper-open
  centre: centroid
  planar_centre: false

field:
  influence_uav_m: 8.0           # not in the paper; our default: R_o between UAVs, > braking distance 6.4 m, well below the 30 m slot spacing
  influence_obs_m: 15.0          # not in the paper; our default: R_o to obstacles, > 2x braking distance (v_max^2/2a_max = 6.4 m)


# escape: used by dpaf-sa only; not in the paper (dpafsa/control/escape.py).
# This file sets no escape parameter: the EscapeParams defaults apply (they
# are the same for every scenario; dump_scenario shows the values in force).  What the geometry asks of them: from the centre UAV's stall point
# the nearest wall edge is 20 m away (x = +-20 m, or z = 20 / 60 m), and the
# line to the slot is clear only once the UAV is past the edge by about
# R_obs = 15 m (less the escape's 3 m clearance); the outer UAVs need 10 m less.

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

obstacles:
  boxes:
    - {min_m: [-20, -1, 20], max_m: [20, 1, 60]}   # the wall

sim:
  dt_s: 0.02
  t_end_s: 120.0                 # long enough to see a stall persist and an escape complete
  record_every: 5                # 10 Hz trajectory is plenty here

safety:
  d_min_m: 1.0

metrics:
  eps_m: 1.0

randomisation:
  initial_position_sigma_m: 2.0  # start noise keeps the lines roughly perpendicular to the wall; the trap persists
  obstacle_jitter_sigma_m: 0.0
  max_redraws: 100
