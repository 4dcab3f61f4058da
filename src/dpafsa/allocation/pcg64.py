"""NumPy's PCG64 inside numba kernels, on the state of the run's own ``numpy.random.Generator``.

Trials draw from ``default_rng(SeedSequence(...))``, whose bit generator is
PCG64.  A compiled loop that must take the same numbers as the Python code
it replaces exports the generator's state into a (6,) uint64 array
(:func:`export_state`), draws from it in the kernel (:func:`random_raw`,
:func:`integers_int64`) and writes it back afterwards (:func:`import_state`),
so the draws before, inside and after the kernel are one stream, exactly as
if every draw had been made in Python.

PCG64 (O'Neill 2014; NumPy's ``pcg64.h``): a 128-bit LCG ``s <- s * M + inc
(mod 2**128)`` held here as two uint64 halves, with the XSL-RR output of the
*new* state (``rotr64(hi ^ lo, hi >> 58)``).  ``random_raw`` is NumPy's
``next_uint64``; ``next_uint32`` uses the generator's 32-bit buffer
(``has_uint32``, ``uinteger``), which the state array carries.

numba's own support for passing a ``Generator`` into ``njit`` code was
checked (numba 0.68): ``rng.integers`` there advances the real generator
and matches NumPy, but ``rng.bit_generator.random_raw`` does not compile
("Unknown attribute 'random_raw'"), and the SA allocator seeds its kernel
with exactly that draw; a plain uint64 state array also keeps the kernels'
signatures free of Python objects (``cache=True``, no per-process function
pointers), so this module is the one used.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "RNG_STATE_SIZE",
    "export_state",
    "import_state",
    "integers_int64",
    "next_uint32",
    "random_raw",
]

RNG_STATE_SIZE = 6
"""Layout of the state array: state hi, state lo, inc hi, inc lo, has_uint32, uinteger."""

_S_HI, _S_LO, _INC_HI, _INC_LO, _HAS32, _UINT = range(RNG_STATE_SIZE)

# PCG_DEFAULT_MULTIPLIER_128 of NumPy's pcg64.h
_MULT_HI = np.uint64(2549297995355413924)  # 0x2360ED051FC65DA4
_MULT_LO = np.uint64(4865540595714422341)  # 0x4385DF649FCCF645
_M32 = np.uint64(0xFFFFFFFF)
_U32 = np.uint64(32)
_U58 = np.uint64(58)
_U63 = np.uint64(63)
_U64 = np.uint64(64)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_MAX64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def export_state(rng: np.random.Generator) -> np.ndarray:
    """The PCG64 state of ``rng`` as a (6,) uint64 array (:data:`RNG_STATE_SIZE` layout).

    Raises TypeError for a generator whose bit generator is not PCG64.
    """
    st = rng.bit_generator.state
    if st.get("bit_generator") != "PCG64":
        raise TypeError(f"rng: expected a PCG64 generator, got {st.get('bit_generator')!r}")
    mask = (1 << 64) - 1
    s, inc = int(st["state"]["state"]), int(st["state"]["inc"])
    return np.array(
        [s >> 64, s & mask, inc >> 64, inc & mask, int(st["has_uint32"]), int(st["uinteger"])],
        dtype=np.uint64,
    )


def import_state(rng: np.random.Generator, state: np.ndarray) -> None:
    """Write a state array (from :func:`export_state`, advanced by kernels) back into ``rng``."""
    a = [int(x) for x in np.asarray(state, dtype=np.uint64)]
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": (a[_S_HI] << 64) | a[_S_LO], "inc": (a[_INC_HI] << 64) | a[_INC_LO]},
        "has_uint32": a[_HAS32],
        "uinteger": a[_UINT],
    }


@njit(cache=True)
def _mul64(a, b):
    """Full 128-bit product of two uint64: (hi, lo)."""
    a0, a1 = a & _M32, a >> _U32
    b0, b1 = b & _M32, b >> _U32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _U32) + (p01 & _M32) + (p10 & _M32)
    lo = (mid << _U32) | (p00 & _M32)
    hi = p11 + (p01 >> _U32) + (p10 >> _U32) + (mid >> _U32)
    return hi, lo


@njit(cache=True)
def random_raw(state):
    """One ``rng.bit_generator.random_raw()``: step the LCG, return XSL-RR of the new state.

    ``state`` (6,) uint64 is advanced in place; returns uint64.
    """
    hi, lo = _mul64(state[_S_LO], _MULT_LO)
    hi = hi + state[_S_HI] * _MULT_LO + state[_S_LO] * _MULT_HI
    lo2 = lo + state[_INC_LO]
    carry = _ONE if lo2 < lo else _ZERO
    hi = hi + state[_INC_HI] + carry
    state[_S_HI] = hi
    state[_S_LO] = lo2
    x = hi ^ lo2
    rot = hi >> _U58
    return (x >> rot) | (x << ((_U64 - rot) & _U63))


@njit(cache=True)
def next_uint32(state):
    """NumPy's ``pcg64_next32``: the buffered high half of a 64-bit draw, else a new draw."""
    if state[_HAS32] != _ZERO:
        state[_HAS32] = _ZERO
        return state[_UINT]
    x = random_raw(state)
    state[_HAS32] = _ONE
    state[_UINT] = x >> _U32
    return x & _M32


@njit(cache=True)
def _bounded_uint64(state, rng):
    """NumPy's ``random_bounded_uint64`` (Lemire, unmasked) for one value in [0, rng]."""
    if rng == _ZERO:
        return _ZERO
    if rng <= _M32:
        if rng == _M32:
            return next_uint32(state)
        excl = rng + _ONE
        m = next_uint32(state) * excl
        left = m & _M32
        if left < excl:
            threshold = (_M32 - rng) % excl
            while left < threshold:
                m = next_uint32(state) * excl
                left = m & _M32
        return m >> _U32
    if rng == _MAX64:
        return random_raw(state)
    excl = rng + _ONE
    hi, left = _mul64(random_raw(state), excl)
    if left < excl:
        threshold = (_MAX64 - rng) % excl
        while left < threshold:
            hi, left = _mul64(random_raw(state), excl)
    return hi


@njit(cache=True)
def integers_int64(state, low, high):
    """``rng.integers(low, high)`` (int64, high exclusive, low < high) drawn from ``state``."""
    rng = np.uint64(high - np.int64(1) - low)
    return np.int64(np.uint64(low) + _bounded_uint64(state, rng))
