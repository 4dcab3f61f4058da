"""Benchmarks (wall times beside yardsticks from the same run), behind ``dpafsa bench``.

Modules: :mod:`.suite` (the sections of ``dpafsa bench`` and their runner),
:mod:`.record` (a result row, the host it ran on), :mod:`.naive` (the naive
NumPy loop: the yardstick of runs and steps), :mod:`.runs` (whole runs, control
steps, one SA reallocation), :mod:`.end_to_end` (``compare``, ``reproduce``,
``hil demo`` as a user runs them), :mod:`.allocation` (SA versus Hungarian per
call), :mod:`.scale` (allocation at N = 1,000 .. 10,000 and the swarm-10k
flight), :mod:`.safety` (the safety filter's kernel versus Clarabel), :mod:`.logs`
(``dpafsa run --mcap`` and the live view's publish cost).

Nothing here is imported by the library; ``python benchmarks/<name>.py`` and
``dpafsa bench`` are the entry points.
"""
