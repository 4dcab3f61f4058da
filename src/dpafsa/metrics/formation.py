"""Formation error of a trajectory and the convergence times derived from it.

The error of UAV i at sample t is measured against the *leader*-relative slot
it is assigned to (the quantity the control law of Eq. 8 drives to zero)::

    e_i(t) = |p_i(t) - (p_0(t) + c_{slot_of_i(t)})|
    E(t)   = sqrt(mean_{i alive} e_i(t)^2)

Lost vehicles (``alive`` False) carry NaN in ``e`` and are left out of E.
"""

from __future__ import annotations

import numpy as np

from dpafsa.metrics import _kernels
from dpafsa.types import Trajectory


def check_trajectory(traj: Trajectory) -> tuple[int, int]:
    """Validate the arrays of ``traj`` that the metrics read; return ``(T, N)``.

    Raises
    ------
    TypeError
        ``traj`` is not a :class:`dpafsa.types.Trajectory`.
    ValueError
        A field has the wrong shape, non-finite values, decreasing times or an
        alive vehicle without a slot; the message names the field.
    """
    if not isinstance(traj, Trajectory):
        raise TypeError(f"traj must be a dpafsa.types.Trajectory, got {type(traj).__name__}")
    t = np.asarray(traj.t)
    if t.ndim != 1 or t.shape[0] < 1:
        raise ValueError(f"traj.t must have shape (T,) with T >= 1, got {t.shape}")
    n_t = t.shape[0]
    p = np.asarray(traj.p)
    if p.ndim != 3 or p.shape[0] != n_t or p.shape[2] != 3 or p.shape[1] < 1:
        raise ValueError(f"traj.p must have shape (T={n_t}, N>=1, 3), got {p.shape}")
    n = p.shape[1]
    expected = {
        "u": (n_t, n, 3),
        "leader_p": (n_t, 3),
        "slot_of": (n_t, n),
        "alive": (n_t, n),
    }
    for name, shape in expected.items():
        got = np.shape(getattr(traj, name))
        if got != shape:
            raise ValueError(f"traj.{name} must have shape {shape}, got {got}")
    slots = np.asarray(traj.slots)
    if slots.ndim != 2 or slots.shape[1] != 3:
        raise ValueError(f"traj.slots must have shape (S, 3), got {slots.shape}")
    for name in ("t", "p", "u", "leader_p", "slots"):
        if not np.all(np.isfinite(np.asarray(getattr(traj, name), dtype=float))):
            raise ValueError(f"traj.{name} must be finite")
    if np.any(np.diff(t) < 0):
        raise ValueError("traj.t must be non-decreasing")
    alive = np.asarray(traj.alive)
    if alive.dtype != np.bool_:
        raise ValueError(f"traj.alive must be bool, got dtype {alive.dtype}")
    slot_of = np.asarray(traj.slot_of)
    if not np.issubdtype(slot_of.dtype, np.integer):
        raise ValueError(f"traj.slot_of must be integer, got dtype {slot_of.dtype}")
    bad = alive & ((slot_of < 0) | (slot_of >= slots.shape[0]))
    if np.any(bad):
        k, i = np.argwhere(bad)[0]
        raise ValueError(
            f"traj.slot_of[{k}, {i}] = {slot_of[k, i]} for an alive vehicle; "
            f"allowed range is [0, {slots.shape[0]})"
        )
    return n_t, n


def formation_error_vectors(traj: Trajectory) -> np.ndarray:
    """Vector error of every UAV to its leader-relative slot.

    Returns
    -------
    (T, N, 3) float64 ``p_i(t) - (leader_p(t) + slots[slot_of_i(t)])`` [m];
    NaN rows for lost vehicles.
    """
    check_trajectory(traj)
    return slot_error_vectors(traj.p, traj.leader_p, traj.slots, traj.slot_of, traj.alive)


def slot_error_vectors(p, leader_p, slots, slot_of, alive) -> np.ndarray:
    """``p_i - (leader_p + slots[slot_of_i])`` without validation, for any leading axes.

    Parameters
    ----------
    p : (..., N, 3) positions [m];  leader_p : (..., 3) [m];  slots : (S, 3) [m];
    slot_of : (..., N) int;  alive : (..., N) bool.

    Returns
    -------
    (..., N, 3) float64; NaN rows for vehicles not alive or without a slot
    (``slot_of < 0``). :func:`formation_error_vectors` is this after
    :func:`check_trajectory`; a live view calls it once per frame.
    """
    slot_of = np.asarray(slot_of)
    has = np.asarray(alive) & (slot_of >= 0)
    slots = np.asarray(slots, dtype=float)
    desired = np.asarray(leader_p, dtype=float)[..., None, :] + slots[np.where(has, slot_of, 0)]
    err = np.asarray(p, dtype=float) - desired
    err[~has] = np.nan
    return err


def formation_error(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Per-UAV slot error e_i(t) and swarm RMS error E(t).

    Returns
    -------
    e : (T, N) float64 [m], NaN for lost vehicles.
    E : (T,) float64 [m], root mean square of ``e`` over the alive vehicles;
        NaN at samples with no alive vehicle.
    """
    n_t, n = check_trajectory(traj)
    return checked_formation_error(traj, n_t, n)


def checked_formation_error(traj: Trajectory, n_t: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`formation_error` of a trajectory :func:`check_trajectory` accepted (it
    returned ``(n_t, n)``): no second validation."""
    e = np.empty((n_t, n))
    big_e = np.empty(n_t)
    # np.linalg.norm(formation_error_vectors(traj), axis=2) and rms_error of it, compiled
    # in one pass, bit for bit
    _kernels.formation_errors(
        np.ascontiguousarray(traj.p, dtype=np.float64),
        np.ascontiguousarray(traj.leader_p, dtype=np.float64),
        np.ascontiguousarray(traj.slots, dtype=np.float64),
        np.ascontiguousarray(traj.slot_of, dtype=np.int64),
        np.ascontiguousarray(traj.alive, dtype=np.bool_),
        e,
        big_e,
    )
    return e, big_e


def rms_error(e: np.ndarray) -> np.ndarray:
    """E = root mean square of the per-vehicle errors ``e`` (..., N) over the non-NaN ones.

    NaN where no vehicle has an error (all lost).
    """
    ok = ~np.isnan(e)
    n_ok = np.count_nonzero(ok, axis=-1)
    sq_sum = np.where(ok, e * e, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        big_e = np.sqrt(sq_sum / n_ok)
    return np.where(n_ok == 0, np.nan, big_e)


def convergence_times(
    t: np.ndarray, big_e: np.ndarray, *, eps_m: float = 1.0
) -> tuple[float | None, float | None]:
    """T_Conv and T_Settle of an error curve.

    Parameters
    ----------
    t : (T,) sample times [s].
    big_e : (T,) formation error E(t) [m]; NaN counts as above ``eps_m``.
    eps_m : convergence threshold [m], > 0.

    Returns
    -------
    t_conv_s : first sample time with ``E <= eps_m``; None if there is none.
    t_settle_s : first sample of the final run of samples with ``E <= eps_m``
        (E stays within the threshold from then to the end); None if the last
        sample is above ``eps_m``.
    """
    t = np.asarray(t, dtype=float)
    big_e = np.asarray(big_e, dtype=float)
    if t.ndim != 1 or big_e.shape != t.shape:
        raise ValueError(f"t and E must have the same shape (T,), got {t.shape} and {big_e.shape}")
    k_conv, k_settle = convergence_indices(big_e, eps_m=eps_m)
    return (
        None if k_conv is None else float(t[k_conv]),
        None if k_settle is None else float(t[k_settle]),
    )


def convergence_indices(big_e: np.ndarray, *, eps_m: float = 1.0) -> tuple[int | None, int | None]:
    """Sample indices of T_Conv and T_Settle (see :func:`convergence_times`)."""
    if not (np.isfinite(eps_m) and eps_m > 0):
        raise ValueError(f"eps_m must be a finite number > 0, got {eps_m}")
    within = np.asarray(big_e, dtype=float) <= eps_m  # NaN compares False
    if not within.any():
        return None, None
    k_conv = int(np.argmax(within))
    if not within[-1]:
        return k_conv, None
    outside = np.flatnonzero(~within)
    return k_conv, 0 if outside.size == 0 else int(outside[-1]) + 1
