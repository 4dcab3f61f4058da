"""Obstacle geometry: spheres, finite vertical cylinders and axis-aligned boxes.

:class:`ObstacleSet` stores each kind as structure-of-arrays and evaluates the
exact signed distance function (SDF, negative inside) and its unit outward
gradient for many points at once.  Columns of every (N, M) result are ordered
spheres, then cylinders, then boxes (see :meth:`ObstacleSet.kinds`).  Units:
metres, local ENU frame (z up).

Queries run as one compiled loop over points x obstacles
(:func:`dpafsa.numerics.geometry.sdf`); ``ObstacleSet._distance_and_gradient_numpy``
is the vectorised NumPy reference with the same formulas and tie-breaks.

Tie-breaks (points where the SDF gradient is not unique), deterministic:
on a sphere centre or on a cylinder axis the radial direction is +x; at a
cylinder's or box's mid-plane the axial sign is +; inside a box, equal face
distances pick the first axis (x, then y, then z); inside a cylinder, equal
side and cap distances pick the side.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpafsa.fields.kernels import as_kernel_array
from dpafsa.numerics import geometry

_KINDS = ("sphere", "cylinder", "box")


def _as_points(p: np.ndarray, name: str = "p") -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: expected an (N, 3) array of points [m], got shape {p.shape}")
    return p


def _unit_or_x(v: np.ndarray, want_unit: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Norm and unit vector along the last axis; zero vectors map to +x."""
    n = np.sqrt(np.einsum("...k,...k->...", v, v))
    if not want_unit:
        return n, None
    safe = np.where(n > 0.0, n, 1.0)
    u = v / safe[..., None]
    tie = np.zeros(v.shape[-1])
    tie[0] = 1.0
    u = np.where((n > 0.0)[..., None], u, tie)
    return n, u


def _sign_pos(x: np.ndarray) -> np.ndarray:
    """Sign of ``x`` with 0 -> +1."""
    return np.where(x < 0.0, -1.0, 1.0)


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """A static set of obstacles, one array per attribute (arrays are made read-only).

    Attributes
    ----------
    spheres_c : (Ms, 3) float64
        Sphere centres [m].
    spheres_r : (Ms,) float64
        Sphere radii [m], > 0.
    cyl_c : (Mc, 2) float64
        Vertical cylinder axis positions (x, y) [m].
    cyl_r : (Mc,) float64
        Cylinder radii [m], > 0.
    cyl_z0, cyl_z1 : (Mc,) float64
        Bottom and top cap heights [m], ``cyl_z1 > cyl_z0``.
    box_lo, box_hi : (Mb, 3) float64
        Opposite corners of axis-aligned boxes [m], ``box_hi > box_lo`` per axis.

    Build with :meth:`from_lists` or :meth:`empty`; ``len(obs) = Ms + Mc + Mb``.
    """

    spheres_c: np.ndarray
    spheres_r: np.ndarray
    cyl_c: np.ndarray
    cyl_r: np.ndarray
    cyl_z0: np.ndarray
    cyl_z1: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray

    def __post_init__(self) -> None:
        shapes = {
            "spheres_c": (None, 3),
            "spheres_r": (None,),
            "cyl_c": (None, 2),
            "cyl_r": (None,),
            "cyl_z0": (None,),
            "cyl_z1": (None,),
            "box_lo": (None, 3),
            "box_hi": (None, 3),
        }
        for attr, shape in shapes.items():
            try:
                a = np.array(getattr(self, attr), dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{attr}: not convertible to a float array ({exc})") from None
            if a.size == 0:
                a = a.reshape((0, *shape[1:]))
            if a.ndim != len(shape) or a.shape[1:] != shape[1:]:
                want = "(M, " + ", ".join(str(s) for s in shape[1:]) + ")" if shape[1:] else "(M,)"
                raise ValueError(f"{attr}: expected shape {want}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{attr}: values must be finite")
            a.setflags(write=False)
            object.__setattr__(self, attr, a)
        for group in (("spheres_c", "spheres_r"), ("cyl_c", "cyl_r", "cyl_z0", "cyl_z1")):
            counts = {g: getattr(self, g).shape[0] for g in group}
            if len(set(counts.values())) > 1:
                raise ValueError(f"obstacle arrays disagree on the count: {counts}")
        if self.box_lo.shape[0] != self.box_hi.shape[0]:
            raise ValueError(
                f"box_lo/box_hi: {self.box_lo.shape[0]} vs {self.box_hi.shape[0]} boxes"
            )
        for attr in ("spheres_r", "cyl_r"):
            bad = np.flatnonzero(getattr(self, attr) <= 0.0)
            if bad.size:
                raise ValueError(f"{attr}: radius must be > 0 m (violated at index {bad.tolist()})")
        bad = np.flatnonzero(self.cyl_z1 <= self.cyl_z0)
        if bad.size:
            raise ValueError(f"cyl_z1: z_max must be > z_min (violated at index {bad.tolist()})")
        bad = np.flatnonzero(np.any(self.box_hi <= self.box_lo, axis=1))
        if bad.size:
            raise ValueError(
                f"box_hi: hi must be > lo on every axis (violated at index {bad.tolist()})"
            )
        # Packed rows for the compiled kernels (private; not a dataclass field).
        object.__setattr__(
            self,
            "_geometry",
            geometry.pack_geometry(
                self.spheres_c,
                self.spheres_r,
                self.cyl_c,
                self.cyl_r,
                self.cyl_z0,
                self.cyl_z1,
                self.box_lo,
                self.box_hi,
            ),
        )
        object.__setattr__(self, "_n_spheres", int(self.spheres_r.shape[0]))
        object.__setattr__(self, "_n_cylinders", int(self.cyl_r.shape[0]))

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls) -> ObstacleSet:
        """An obstacle-free world."""
        return cls.from_lists()

    @classmethod
    def from_lists(
        cls,
        spheres: Sequence[tuple[Sequence[float], float]] = (),
        cylinders: Sequence[tuple[Sequence[float], float, float, float]] = (),
        boxes: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
    ) -> ObstacleSet:
        """Build from plain lists (what a scenario file holds).

        Parameters
        ----------
        spheres : sequence of ``((x, y, z), r)``
            Centre [m] and radius [m].
        cylinders : sequence of ``((x, y), r, z_min, z_max)``
            Axis position [m], radius [m], bottom and top heights [m].
        boxes : sequence of ``((lx, ly, lz), (hx, hy, hz))``
            Low and high corners [m].

        Raises
        ------
        ValueError
            Malformed entries (naming the list and index) or invalid geometry.
        """

        def unpack(items, name: str, n_fields: int) -> list[tuple]:
            out = []
            for i, item in enumerate(items):
                try:
                    parts = tuple(item)
                except TypeError:
                    parts = ()
                if len(parts) != n_fields:
                    raise ValueError(f"{name}[{i}]: expected {n_fields} entries, got {item!r}")
                out.append(parts)
            return out

        sp = unpack(spheres, "spheres", 2)
        cy = unpack(cylinders, "cylinders", 4)
        bx = unpack(boxes, "boxes", 2)
        return cls(
            spheres_c=[s[0] for s in sp],
            spheres_r=[s[1] for s in sp],
            cyl_c=[c[0] for c in cy],
            cyl_r=[c[1] for c in cy],
            cyl_z0=[c[2] for c in cy],
            cyl_z1=[c[3] for c in cy],
            box_lo=[b[0] for b in bx],
            box_hi=[b[1] for b in bx],
        )

    def translated(self, offsets: np.ndarray) -> ObstacleSet:
        """A copy with every obstacle moved rigidly.

        Parameters
        ----------
        offsets : (3,) or (M, 3) float64
            Displacement [m] of all obstacles, or one row per obstacle in
            column order (spheres, cylinders, boxes).  A cylinder moves its
            axis by ``(dx, dy)`` and both caps by ``dz``.
        """
        m = len(self)
        off = np.asarray(offsets, dtype=np.float64)
        if off.shape == (3,):
            off = np.broadcast_to(off, (m, 3))
        if off.shape != (m, 3):
            raise ValueError(f"offsets: expected shape (3,) or ({m}, 3), got {off.shape}")
        if not np.all(np.isfinite(off)):
            raise ValueError("offsets: values must be finite")
        ms, mc = self.spheres_r.shape[0], self.cyl_r.shape[0]
        o_s, o_c, o_b = off[:ms], off[ms : ms + mc], off[ms + mc :]
        return ObstacleSet(
            spheres_c=self.spheres_c + o_s,
            spheres_r=self.spheres_r,
            cyl_c=self.cyl_c + o_c[:, :2],
            cyl_r=self.cyl_r,
            cyl_z0=self.cyl_z0 + o_c[:, 2],
            cyl_z1=self.cyl_z1 + o_c[:, 2],
            box_lo=self.box_lo + o_b,
            box_hi=self.box_hi + o_b,
        )

    def jittered(
        self, rng: np.random.Generator, sigma_m: float, *, horizontal_only: bool = True
    ) -> ObstacleSet:
        """A copy with each obstacle moved by Gaussian noise (Monte Carlo obstacle jitter).

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness; exactly one ``rng.normal(size=(M, 3))`` draw is made.
        sigma_m : float
            Standard deviation [m] per axis, >= 0.
        horizontal_only : bool, keyword-only
            If True (default) the vertical component is zeroed, so obstacles
            standing on the ground stay on it.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
        sigma = float(sigma_m)
        if not np.isfinite(sigma) or sigma < 0.0:
            raise ValueError(f"sigma_m: must be finite and >= 0 m, got {sigma_m}")
        off = sigma * rng.normal(size=(len(self), 3))
        if horizontal_only:
            off[:, 2] = 0.0
        return self.translated(off)

    # ------------------------------------------------------------------ queries
    def __len__(self) -> int:
        return int(self.spheres_r.shape[0] + self.cyl_r.shape[0] + self.box_lo.shape[0])

    def __repr__(self) -> str:
        return (
            f"ObstacleSet(spheres={self.spheres_r.shape[0]}, cylinders={self.cyl_r.shape[0]}, "
            f"boxes={self.box_lo.shape[0]})"
        )

    def kinds(self) -> list[str]:
        """Kind of each obstacle (``"sphere"``, ``"cylinder"``, ``"box"``) in column order."""
        counts = (self.spheres_r.shape[0], self.cyl_r.shape[0], self.box_lo.shape[0])
        return [k for k, n in zip(_KINDS, counts, strict=True) for _ in range(n)]

    def bounding_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box of each obstacle.

        Returns
        -------
        lo, hi : (M, 3) float64
            Low and high corners [m], column order of :meth:`distance`.
        """
        r_s = self.spheres_r[:, None]
        cyl_lo = np.column_stack([self.cyl_c - self.cyl_r[:, None], self.cyl_z0])
        cyl_hi = np.column_stack([self.cyl_c + self.cyl_r[:, None], self.cyl_z1])
        lo = np.concatenate([self.spheres_c - r_s, cyl_lo, self.box_lo]).reshape(-1, 3)
        hi = np.concatenate([self.spheres_c + r_s, cyl_hi, self.box_hi]).reshape(-1, 3)
        return lo, hi

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Exact signed distance from points to each obstacle surface.

        Same formulas as :meth:`distance_and_gradient`, without the gradient.

        Parameters
        ----------
        p : (N, 3) float64
            Query points [m].

        Returns
        -------
        (N, M) float64
            Signed distance [m]: positive outside, zero on the surface, negative inside.
        """
        return self._evaluate(_as_points(p), want_grad=False)[0]

    def distance_and_gradient(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance and its unit outward gradient.

        Spheres: ``d = |p - c| - r``.  Cylinders (capped, vertical): with radial
        excess ``q_r = |p_xy - c| - r`` and axial excess ``q_z = |z - z_m| - h``
        (``z_m``, ``h`` cap mid-height and half-height),
        ``d = min(max(q_r, q_z), 0) + |(max(q_r, 0), max(q_z, 0))|``.
        Boxes: with ``q = |p - m| - h`` per axis (centre m, half-extent h),
        ``d = |max(q, 0)| + min(max_k q_k, 0)``.  Outside, the gradient points
        from the nearest surface point to ``p`` (so at edges and corners it is
        diagonal); inside, it is the outward normal of the nearest face.

        Parameters
        ----------
        p : (N, 3) float64
            Query points [m].

        Returns
        -------
        d : (N, M) float64
            Signed distance [m].
        g : (N, M, 3) float64
            Unit vectors, ``grad d`` where it exists (tie-breaks: module docstring).
        """
        return self._evaluate(_as_points(p), want_grad=True)

    def _evaluate(self, p: np.ndarray, *, want_grad: bool) -> tuple[np.ndarray, np.ndarray | None]:
        # One compiled loop over points x obstacles (dpafsa.numerics.geometry.sdf).
        p = as_kernel_array(p)
        n, m = p.shape[0], self._geometry.shape[0]
        d = np.empty((n, m))
        g = np.empty((n, m, 3)) if want_grad else geometry.NO_GRADIENT
        geometry.sdf(p, self._geometry, self._n_spheres, self._n_cylinders, d, g, want_grad)
        return d, (g if want_grad else None)

    def _distance_and_gradient_numpy(
        self, p: np.ndarray, *, want_grad: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """NumPy reference of :meth:`distance_and_gradient` (same formulas and tie-breaks).

        Kept for differential tests of the compiled kernel; without
        ``want_grad`` the second result may be None.
        """
        p = _as_points(p)
        n = p.shape[0]
        parts = [
            kernel(p, want_grad)
            for kernel, count in (
                (self._sphere_sdf, self.spheres_r.shape[0]),
                (self._cylinder_sdf, self.cyl_r.shape[0]),
                (self._box_sdf, self.box_lo.shape[0]),
            )
            if count
        ]
        if not parts:
            return np.zeros((n, 0)), np.zeros((n, 0, 3))
        if len(parts) == 1:
            return parts[0]
        d = np.concatenate([a for a, _ in parts], axis=1)
        g = np.concatenate([b for _, b in parts], axis=1) if want_grad else None
        return d, g

    def _sphere_sdf(self, p: np.ndarray, want_grad: bool):
        n, u = _unit_or_x(p[:, None, :] - self.spheres_c[None, :, :], want_grad)
        return n - self.spheres_r[None, :], u

    def _cylinder_sdf(self, p: np.ndarray, want_grad: bool):
        rho_xy, e_r = _unit_or_x(p[:, None, :2] - self.cyl_c[None, :, :], want_grad)
        z_mid = 0.5 * (self.cyl_z0 + self.cyl_z1)
        half = 0.5 * (self.cyl_z1 - self.cyl_z0)
        dz = p[:, None, 2] - z_mid[None, :]
        q_r = rho_xy - self.cyl_r[None, :]
        q_z = np.abs(dz) - half[None, :]
        a_r, a_z = np.maximum(q_r, 0.0), np.maximum(q_z, 0.0)
        outside_len = np.hypot(a_r, a_z)
        d = np.minimum(np.maximum(q_r, q_z), 0.0) + outside_len
        if not want_grad:
            return d, None
        s_z = _sign_pos(dz)
        outside = outside_len > 0.0
        safe = np.where(outside, outside_len, 1.0)
        # Outside: (a_r e_r + a_z s_z e_z) / |.|; inside: normal of the nearer of side and cap.
        w_r = np.where(outside, a_r / safe, (q_r >= q_z).astype(np.float64))
        w_z = np.where(outside, a_z / safe, (q_r < q_z).astype(np.float64))
        return d, np.concatenate([e_r * w_r[..., None], (s_z * w_z)[..., None]], axis=-1)

    def _box_sdf(self, p: np.ndarray, want_grad: bool):
        centre = 0.5 * (self.box_lo + self.box_hi)
        half = 0.5 * (self.box_hi - self.box_lo)
        rel = p[:, None, :] - centre[None, :, :]
        q = np.abs(rel) - half[None, :, :]
        a = np.maximum(q, 0.0)
        outside_len = np.sqrt(np.einsum("nmk,nmk->nm", a, a))
        d = outside_len + np.minimum(q.max(axis=-1), 0.0)
        if not want_grad:
            return d, None
        s = _sign_pos(rel)
        outside = outside_len > 0.0
        safe = np.where(outside, outside_len, 1.0)
        g_out = s * a / safe[..., None]
        g_in = s * (np.arange(3) == np.argmax(q, axis=-1)[..., None])
        return d, np.where(outside[..., None], g_out, g_in)
