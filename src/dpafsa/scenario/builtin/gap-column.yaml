# gap-column: the paper square becomes a column to pass a gap between two
# walls, then re-forms the square behind it (not in the paper; the allocation study's shape change).
#
# Where allocation decides who flies where: at each formation change the slot
# set is replaced (formation.schedule) and every method assigns the 8 UAVs to
# the new slots; static keeps UAV i on slot i of each set, the others solve
# the assignment.  Values marked "paper" are the paper's; every other value is
# "not in the paper; our choice: ... because ...".
#
# Geometry (leader p_0(t) = (3t, 0, 40) m; slots are offsets from p_0):
#   t = 0 .. 10 s   paper square (60 m x 60 m, corners at +-30 m)
#   walls           two boxes x in [150, 160] m, |y| >= 8 m, z 0..100 m: a
#                   16 m gap on the flight line y = 0
#   t = 10 s        -> column: 8 slots on the flight line, x = +35 .. -35 m, 10 m apart
#                   the front slot (+35 m) reaches the walls' field (x = 150 - 15 m)
#                   at t = (135 - 35) / 3 = 33.3 s: 23.3 s after the change to form the column
#   t = 72 s        -> paper square again: the tail slot (-35 m) leaves the field
#                   (x = 160 + 15 m) at t = (175 + 35) / 3 = 70 s; the square's rear
#                   corners (-30 m) are then at x = 186 m, clear of it
#   t = 72 .. 110 s re-forming behind the walls
# (tests/test_allocation_study.py recomputes these times from the file.)
# Sensing is exact (no `sensing` section): the geometry scenario on its own;
# the allocation study of `dpafsa reproduce --allocation-study` flies it
# through paper-obstacles-noisy's sensing model.

name: gap-column
description: The paper square (8 UAVs, leader at (3, 0, 0) m/s) becomes a column at t = 10 s to pass a 16 m gap between two walls at x = 150-160 m and re-forms the square at t = 72 s (formation.schedule; not in the paper).

run:
  method: dpaf-sa
  field: null            # null = the method's field (cotangent, Eq. 7)
  seed: 0
  trial: null

vehicles:
  # not in the paper; our choice: the square's slots around the leader start, because
  # the scenario is about the reconfigurations, not the first assembly (Monte Carlo
  # trials add the randomisation's start noise)
  initial_positions_m:
    - [0, 30, 40]
    - [30, 30, 40]
    - [30, 0, 40]
    - [30, -30, 40]
    - [0, -30, 40]
    - [-30, -30, 40]
    - [-30, 0, 40]
    - [-30, 30, 40]
  initial_velocities_m_s: null   # not in the paper; our choice: start at rest, because paper-open does
  radius_m: 0.06                 # paper, Table 2
  v_max_mps: 8.0                 # not in the paper; our choice: as paper-open, because the vehicles are the same
  a_max_mps2: 5.0                # not in the paper; our choice: as paper-open, because the vehicles are the same

leader:
  kind: constant-velocity
  start_m: [0, 0, 40]            # not in the paper; our choice: the origin at paper-open's 40 m altitude, because the walls are placed relative to it
  velocity_mps: [3, 0, 0]        # not in the paper; our choice: the paper's 3 m/s per axis, along x only, because an axis-aligned flight makes the wall and slot geometry readable

formation:
  shape: paper-square            # paper, Sec. 4.1
  spacing_m: 10.0
  slots_m: null
  n_slots: null
  schedule:
    # not in the paper; our choice: a column along the flight direction (x), 10 m apart,
    # because 10 m > R_o between UAVs (8 m) keeps neighbours out of each other's field
    # while the column stays 70 m long; at t = 10 s, because the start noise has decayed
    # by then and the front slot meets the walls' field 23.3 s later (geometry above)
    - t_s: 10.0
      shape: explicit
      slots_m:
        - [35, 0, 0]
        - [25, 0, 0]
        - [15, 0, 0]
        - [5, 0, 0]
        - [-5, 0, 0]
        - [-15, 0, 0]
        - [-25, 0, 0]
        - [-35, 0, 0]
    # not in the paper; our choice: the square again at t = 72 s, because the tail slot
    # leaves the walls' field at 70 s (geometry above)
    - t_s: 72.0
      shape: paper-square
      spacing_m: 10.0

topology:
  kind: chain                    # paper, Eq. 9
  matrix: null
  pinned: null

allocation:
  period_s: 0.1                  # not in the paper; our choice: as paper-open, because the allocators are the same
  centre: centroid               # paper, Eq. 4
  planar_centre: false           # not in the paper; our choice: as paper-open (3-D centroid), because nothing here is planar-specific

field:
  influence_uav_m: 8.0           # not in the paper; our choice: as paper-open, because the vehicles are the same
  influence_obs_m: 15.0          # not in the paper; our choice: as paper-obstacles, because the field is the same; a UAV on the flight line is 8 m from each wall inside the gap
  classic:
    k_r: 1000.0                  # not in the paper; our choice: as paper-obstacles, because the field is the same
  cotangent:
    k: 5.0                       # not in the paper; our choice: as paper-obstacles, because the field is the same

control:
  # not in the paper; our choice: paper-obstacles' gains (MODEL.md sec. 10), because
  # the vehicles and the field are the same
  k_u1: 0.5
  k_u2: 1.4
  k_u3: 3.0
  saturate_consensus: true       # not in the paper; our choice: as paper-obstacles, see docs/model-in-code.md, "Saturated position terms"

obstacles:                       # not in the paper; our choice: two walls with a 16 m gap (geometry above), because the 60 m square cannot pass it and a 70 m column on y = 0 can, 8 m from each wall
  spheres: []
  cylinders: []
  boxes:
    - {min_m: [150, 8, 0], max_m: [160, 100, 100]}       # wall at y >= 8 m, z up to 100 m (not flown over at 40 m)
    - {min_m: [150, -100, 0], max_m: [160, -8, 100]}     # wall at y <= -8 m

sim:
  dt_s: 0.02                     # not in the paper; our choice: as paper-open, because the dynamics are the same
  t_end_s: 110.0                 # not in the paper; our choice: 38 s after the last change, because the swarm re-assembles 40 m offsets at ~5 m/s relative speed well within that
  record_every: 1

safety:
  d_min_m: 1.0                   # paper, Table 2

metrics:
  eps_m: 1.0                     # not in the paper; our choice: as paper-open, because the metrics are the same

randomisation:                   # Monte Carlo trials only
  initial_position_sigma_m: 2.0  # not in the paper; our choice: as paper-open, because the start noise of the other scenarios is 2 m
  obstacle_jitter_sigma_m: 0.0   # not in the paper; our choice: no wall jitter, because a moved wall would narrow the gap below what the column needs
  max_redraws: 100
