# apf-cup: a concave potential-field trap (not in the paper; the second test
# case, after apf-trap, for the "SA probabilistic jump" escape of MODEL.md
# sec. 9).  apf-trap with two side walls: a U-shaped cup open towards the
# UAVs, the classic concave local minimum of artificial potential fields.
#
#        y (m)
#         20      o     o     o          slots: leader (0, 20, 40) + (-10|0|10, 0, 0), leader at rest
#          1   |===================|     back wall x -20..20, y -1..1; side walls x -22..-20 and 20..22,
#              |                   |       y -21..1; all z 20..60 (40 m tall)
#        -21   |                   |     the cup's mouth
#        -30      *     *     *          starts (-10|0|10, -30, 40)
#              -20    0    10  20    x (m)
#
# The UAVs fly into the cup and stall in front of the back wall exactly as
# in apf-trap; going round now means climbing over the rim (z = 60 m),
# diving under it (z = 20 m) or backing out of the mouth and round a side
# wall.  Same vehicles, gains, fields and escape defaults as apf-trap.

name: apf-cup
description: Concave potential-field trap - 3 UAVs fly into a U-shaped cup (40 m wide, 20 m deep, 40 m tall), slots behind its back wall; stalls without escape.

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
# This file sets no escape parameter: the EscapeParams defaults apply.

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
    - {min_m: [-20, -1, 20], max_m: [20, 1, 60]}     # back wall
    - {min_m: [-22, -21, 20], max_m: [-20, 1, 60]}   # left side wall, 20 m deep
    - {min_m: [20, -21, 20], max_m: [22, 1, 60]}     # right side wall

sim:
  dt_s: 0.02
  t_end_s: 120.0                 # long enough to see a stall persist and an escape complete
  record_every: 5                # 10 Hz trajectory is plenty here

safety:
  d_min_m: 1.0

metrics:
  eps_m: 1.0

randomisation:
  initial_position_sigma_m: 2.0  # as apf-trap
  obstacle_jitter_sigma_m: 0.0
  max_redraws: 100
