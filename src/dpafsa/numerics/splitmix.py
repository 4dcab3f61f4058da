"""SplitMix64 (Steele, Lea, Flood 2014; the seeding generator of xoshiro) in compiled code.

The simulated-annealing kernels (:mod:`dpafsa.allocation.annealing_kernels`)
draw their moves from it, and the sensing model (:mod:`dpafsa.sensing.kernels`)
uses it as a counter-based hash (output = mix(input + gamma)) for packet loss.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
_SH11 = np.uint64(11)
_SH27 = np.uint64(27)
_SH30 = np.uint64(30)
_SH31 = np.uint64(31)
_INV_2_53 = 1.0 / 9007199254740992.0


@njit(cache=True)
def splitmix64(state):
    """Advance the SplitMix64 state (uint64); return ``(new_state, 64-bit output)``."""
    state = state + _GAMMA
    z = state
    z = (z ^ (z >> _SH30)) * _MUL1
    z = (z ^ (z >> _SH27)) * _MUL2
    return state, z ^ (z >> _SH31)


@njit(cache=True)
def unit_float(z):
    """Top 53 bits of the uint64 ``z`` as a float in [0, 1)."""
    return np.float64(z >> _SH11) * _INV_2_53
