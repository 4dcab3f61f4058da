"""Safety filter after Eq. 8 (not in the DPAF-SA paper): braking-distance control barriers.

Each control step the nominal inputs (Eq. 8) are changed as little as possible so that
every pair of vehicles and every vehicle-obstacle pair in range keeps a braking-distance
barrier h >= 0 (Wang, Ames and Egerstedt 2016) under |u| <= a_max; see
:mod:`dpafsa.safety.barrier` for the math and docs/MODEL.md, "Safety filter (not in the
paper)".

- :func:`filter_decentralized`: the compiled per-step kernel (arrays and scalars only),
  each vehicle solving its own 3-variable QP exactly (:mod:`dpafsa.safety._qp`).
- :class:`SafetyFilter` / :class:`SafetyParams` / :class:`SafetyResult`: the Python API,
  decentralized or centralized (one QP, Clarabel, imported on first use).
"""

from dpafsa.safety.barrier import (
    FLAG_FALLBACK,
    FLAG_LOST,
    FLAG_MODIFIED,
    FLAG_UNCHANGED,
    N_STATS,
    STAT_FALLBACK,
    STAT_INSIDE,
    STAT_MAX_CHANGE,
    STAT_MODIFIED,
    STAT_ROWS,
    STAT_SUM_CHANGE,
    BarrierParams,
    filter_decentralized,
)
from dpafsa.safety.filter import (
    FILTER_MODES,
    SafetyFilter,
    SafetyParams,
    SafetyResult,
    candidate_pairs,
    filter_centralized,
)

__all__ = [
    "BarrierParams",
    "FILTER_MODES",
    "FLAG_FALLBACK",
    "FLAG_LOST",
    "FLAG_MODIFIED",
    "FLAG_UNCHANGED",
    "N_STATS",
    "STAT_FALLBACK",
    "STAT_INSIDE",
    "STAT_MAX_CHANGE",
    "STAT_MODIFIED",
    "STAT_ROWS",
    "STAT_SUM_CHANGE",
    "SafetyFilter",
    "SafetyParams",
    "SafetyResult",
    "candidate_pairs",
    "filter_centralized",
    "filter_decentralized",
]
