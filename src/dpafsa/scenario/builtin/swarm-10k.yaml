# swarm-10k: 10,000 vehicles, a shape change mid-flight (grid -> rings -> grid).
#
# Not in the paper: the scale of a drone show.  The swarm starts on a 100 x 100
# grid, forms the 8 m slot grid around the virtual leader, changes to a disc of
# concentric rings (formation.schedule at 40 s) and back to the grid (at 100 s);
# each change is a 10,000 x 10,000 assignment, solved exactly by the scalable
# allocator (method sparse-dp) without a dense matrix: the first call after a
# change is seeded by an eps-scaling auction (~3 s; was ~8 minutes without
# it), the calls during the reshuffle take ~0.2 s, steady reallocations
# ~15-30 ms (docs/scale.md).  Fields and topology use
# the compiled step's cell list, so their cost grows with the number of close
# pairs, not N^2.  The trajectory is recorded at 1 Hz (record_every 50) so the
# run folder stays small.

name: swarm-10k
description: Scale run - 10,000 UAVs, grid -> rings -> grid (shape changes at 40 s and 100 s), all-pinned topology, no obstacles, 140 s (not in the paper).

run:
  method: sparse-dp            # our choice: the exact scalable allocator; the paper's SA cannot sort 10,000 vehicles (docs/scale.md, "SA at scale")
  field: null
  seed: 0
  trial: null

vehicles:
  initial_grid:                 # generated starts (instead of initial_positions_m)
    n: 10000
    spacing_m: 8.0              # our choice: the slot grid's spacing, 10 m below it (a show's launch pad): the first 10,000-vehicle assignment is then a quick one (from a 6 m grid it would be a cold reshuffle, ~7 s with the auction seed: docs/scale.md)
    origin_m: [-396, -396, 30]   # our choice: the 100 x 100 start grid under the slot grid (make_slots grid, centred on the leader at t = 0)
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
  schedule:                     # our choice: two shape changes, each long enough to complete at v_max 8 m/s
    - {t_s: 40.0, shape: rings, spacing_m: 8.0}   # a disc of concentric rings (radius ~450 m)
    - {t_s: 100.0, shape: grid, spacing_m: 8.0}   # back to the grid

topology:
  kind: all-pinned

allocation:
  period_s: 1.0                 # our choice for scale runs: a 10,000-vehicle reallocation every second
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
  t_end_s: 140.0               # our choice: 40 s to form, 60 s on the rings, 40 s back
  record_every: 50              # 1 Hz: 141 x 10,000 x 3 samples per array (~34 MB per array)

safety:
  d_min_m: 1.0

randomisation:
  initial_position_sigma_m: 2.0
  obstacle_jitter_sigma_m: 0.0
  max_redraws: 100
