# large-swarm: N = 1000 for scale and timing runs (not in the paper, which
# flies N = 8).  Nothing here is tuned for formation quality; it exercises the
# vectorised step, the KD-tree repulsion and the allocators at size.
#
# Starts: a 32-column grid, 6 m apart, lower-left corner (-93, -93, 30) m, so
# it is centred on the leader's start in x-y and 10 m below the formation.
# Slots: the `grid` shape (near-square, 32 x 32 minus 24, 8 m apart, centred
# on the leader) - 8 m > R_uav = 5 m, so a converged formation feels no
# inter-UAV repulsion.  Topology all-pinned: a 1000-long chain (Eq. 9) would
# take far longer than t_end to propagate the leader's state.

name: large-swarm
description: Scale run - 1000 UAVs from a 6 m start grid into a 32 x 32 slot grid (8 m), all-pinned topology, no obstacles, 30 s.

run:
  method: dpaf-sa
  field: null
  seed: 0
  trial: null

vehicles:
  initial_grid:                 # generated starts (instead of initial_positions_m)
    n: 1000
    spacing_m: 6.0              # > 2 d_min, so Monte Carlo start noise rarely needs a redraw
    origin_m: [-93, -93, 30]
  radius_m: 0.06                # paper, Table 2
  v_max_mps: 8.0                 # not in the paper; our default: a small multirotor cruise limit, ~2x the leader speed to catch up
  a_max_mps2: 5.0               # as paper-open

leader:
  kind: constant-velocity
  start_m: [0, 0, 40]
  velocity_mps: [3, 3, 0]       # paper, Sec. 4.1

formation:
  shape: grid
  spacing_m: 8.0
  n_slots: null                 # one slot per vehicle

topology:
  kind: all-pinned

allocation:
  period_s: 1.0                 # our choice for scale runs: a 1000 x 1000 assignment every second, not every 0.1 s
  centre: centroid
  planar_centre: false

field:
  influence_uav_m: 8.0           # not in the paper; our default: R_o between UAVs, > braking distance 6.4 m, well below the 30 m slot spacing
  influence_obs_m: 15.0          # not in the paper; our default: R_o to obstacles, > 2x braking distance (v_max^2/2a_max = 6.4 m)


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

obstacles:                      # none: a pure scale test
  spheres: []
  cylinders: []
  boxes: []

sim:
  dt_s: 0.02
  t_end_s: 30.0                 # short: scale runs measure time per step
  record_every: 10              # 5 Hz trajectory keeps 1000 x 151 x 3 samples per array

safety:
  d_min_m: 1.0

randomisation:
  initial_position_sigma_m: 2.0
  obstacle_jitter_sigma_m: 0.0
  max_redraws: 100
