"""Interactive 3-D replay of a run (plotly): UAVs with trails, leader, slots, obstacles.

:func:`replay_figure` builds a plotly figure with one animation frame per
(down-sampled) trajectory sample, a time slider and play / pause buttons;
:func:`write_replay_html` writes it as a self-contained HTML file (plotly.js
inline, no network). The report (:mod:`dpafsa.viz.report`) embeds several of
these figures in one page with plotly.js included once.

Trace order (fixed, the frames update traces 0-3 only)::

    0 trails   1 UAVs   2 leader   3 slots   4 leader path   5 full paths   6.. obstacles
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go

from dpafsa.types import Trajectory

#: Traces updated by the animation frames (see the module docstring).
ANIMATED_TRACES = (0, 1, 2, 3)
_COLOURSCALE = "Turbo"
_OBSTACLE_STYLE = {"color": "#8a8f98", "opacity": 0.45, "flatshading": True, "hoverinfo": "name"}


def _frame_indices(n_samples: int, max_frames: int) -> np.ndarray:
    if max_frames < 2:
        raise ValueError(f"max_frames must be >= 2, got {max_frames}")
    if n_samples <= max_frames:
        return np.arange(n_samples)
    return np.unique(np.round(np.linspace(0, n_samples - 1, max_frames)).astype(np.int64))


def _f32(a: np.ndarray) -> np.ndarray:
    # float32 is plenty for a picture (mm at km scale) and halves the embedded JSON.
    return np.ascontiguousarray(a, dtype=np.float32)


def _polyline(points: np.ndarray) -> np.ndarray:
    """(N, K, 3) -> one (N*(K+1), 3) array with a NaN row after each vehicle (line gaps)."""
    n, k, _ = points.shape
    out = np.full((n, k + 1, 3), np.nan)
    out[:, :k] = points
    return out.reshape(-1, 3)


def _trail_trace_data(p: np.ndarray, alive: np.ndarray, k: int, trail: int) -> dict:
    lo = max(0, k - trail)
    seg = np.array(p[lo : k + 1].transpose(1, 0, 2), dtype=float)  # (N, L, 3)
    seg[~alive[lo : k + 1].T] = np.nan
    xyz = _polyline(seg)
    n, length = seg.shape[:2]
    # Colour arrays go out as plain lists: plotly.js does not take typed arrays as colours.
    colour = np.repeat(np.arange(n), length + 1).tolist()
    return {
        "x": _f32(xyz[:, 0]),
        "y": _f32(xyz[:, 1]),
        "z": _f32(xyz[:, 2]),
        "line": {"color": colour},
    }


def _uav_trace_data(p: np.ndarray, alive: np.ndarray, slot_of: np.ndarray, k: int) -> dict:
    q = np.array(p[k], dtype=float)
    q[~alive[k]] = np.nan
    text = [
        f"UAV {i + 1}: slot {int(s) + 1}" if s >= 0 else f"UAV {i + 1}: lost"
        for i, s in enumerate(slot_of[k])
    ]
    return {"x": _f32(q[:, 0]), "y": _f32(q[:, 1]), "z": _f32(q[:, 2]), "text": text}


def _point(xyz: np.ndarray) -> dict:
    xyz = np.atleast_2d(xyz)
    return {"x": _f32(xyz[:, 0]), "y": _f32(xyz[:, 1]), "z": _f32(xyz[:, 2])}


def _geometry(obstacles: Any, name: str, width: int) -> np.ndarray:
    a = np.asarray(getattr(obstacles, name, ()), dtype=float)
    return a.reshape(-1, width) if width > 1 else a.reshape(-1)


def _sphere_mesh(c: np.ndarray, r: float, n_u: int = 20, n_v: int = 10):
    u = np.linspace(0.0, 2.0 * np.pi, n_u, endpoint=False)
    v = np.linspace(0.0, np.pi, n_v + 1)
    vv, uu = np.meshgrid(v, u, indexing="ij")  # (n_v+1, n_u)
    pts = np.stack([np.cos(uu) * np.sin(vv), np.sin(uu) * np.sin(vv), np.cos(vv)], axis=-1).reshape(
        -1, 3
    )
    pts = c + r * pts
    tri = []
    for a in range(n_v):
        for b in range(n_u):
            p00 = a * n_u + b
            p01 = a * n_u + (b + 1) % n_u
            p10 = (a + 1) * n_u + b
            p11 = (a + 1) * n_u + (b + 1) % n_u
            tri += [(p00, p10, p11), (p00, p11, p01)]
    return pts, np.array(tri, dtype=np.int64)


def _cylinder_mesh(c: np.ndarray, r: float, z0: float, z1: float, n_u: int = 28):
    u = np.linspace(0.0, 2.0 * np.pi, n_u, endpoint=False)
    ring = np.stack([c[0] + r * np.cos(u), c[1] + r * np.sin(u)], axis=-1)
    bottom = np.column_stack([ring, np.full(n_u, z0)])
    top = np.column_stack([ring, np.full(n_u, z1)])
    centres = np.array([[c[0], c[1], z0], [c[0], c[1], z1]])
    pts = np.vstack([bottom, top, centres])
    cb, ct = 2 * n_u, 2 * n_u + 1
    tri = []
    for b in range(n_u):
        b1 = (b + 1) % n_u
        tri += [(b, b1, n_u + b1), (b, n_u + b1, n_u + b), (cb, b1, b), (ct, n_u + b, n_u + b1)]
    return pts, np.array(tri, dtype=np.int64)


def _box_mesh(lo: np.ndarray, hi: np.ndarray):
    pts = np.array([[(hi if (k >> d) & 1 else lo)[d] for d in range(3)] for k in range(8)])
    # Two triangles per face; corner k has bit d set when coordinate d is at hi.
    faces = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    tri = [t for a, b, c, d in faces for t in ((a, b, c), (a, c, d))]
    return pts, np.array(tri, dtype=np.int64)


def _merged_mesh(name: str, meshes: list[tuple[np.ndarray, np.ndarray]]) -> go.Mesh3d:
    pts, tris, offset = [], [], 0
    for p, t in meshes:
        pts.append(p)
        tris.append(t + offset)
        offset += len(p)
    xyz = np.vstack(pts)
    ijk = np.vstack(tris)
    return go.Mesh3d(
        x=_f32(xyz[:, 0]),
        y=_f32(xyz[:, 1]),
        z=_f32(xyz[:, 2]),
        i=ijk[:, 0].astype(np.int32),
        j=ijk[:, 1].astype(np.int32),
        k=ijk[:, 2].astype(np.int32),
        name=name,
        showlegend=True,
        **_OBSTACLE_STYLE,
    )


def obstacle_traces(obstacles: Any) -> list[go.Mesh3d]:
    """One Mesh3d trace per obstacle kind (spheres, cylinders, boxes) that is present.

    ``obstacles`` is read through the attributes of :class:`dpafsa.fields.ObstacleSet`
    (``spheres_c (K,3), spheres_r (K,), cyl_c (L,2), cyl_r, cyl_z0, cyl_z1 (L,),
    box_lo, box_hi (B,3)``); missing attributes or ``None`` mean no obstacles.
    """
    if obstacles is None:
        return []
    out = []
    spheres = [
        _sphere_mesh(c, float(r))
        for c, r in zip(
            _geometry(obstacles, "spheres_c", 3), _geometry(obstacles, "spheres_r", 1), strict=True
        )
    ]
    if spheres:
        out.append(_merged_mesh(f"spheres ({len(spheres)})", spheres))
    cyls = [
        _cylinder_mesh(c, float(r), float(z0), float(z1))
        for c, r, z0, z1 in zip(
            _geometry(obstacles, "cyl_c", 2),
            _geometry(obstacles, "cyl_r", 1),
            _geometry(obstacles, "cyl_z0", 1),
            _geometry(obstacles, "cyl_z1", 1),
            strict=True,
        )
    ]
    if cyls:
        out.append(_merged_mesh(f"cylinders ({len(cyls)})", cyls))
    boxes = [
        _box_mesh(lo, hi)
        for lo, hi in zip(
            _geometry(obstacles, "box_lo", 3), _geometry(obstacles, "box_hi", 3), strict=True
        )
    ]
    if boxes:
        out.append(_merged_mesh(f"boxes ({len(boxes)})", boxes))
    return out


def _eye(leader: np.ndarray) -> dict:
    """Camera looking across the leader's path (from its right), slightly from above."""
    d = leader[-1, :2] - leader[0, :2]
    norm = float(np.hypot(*d))
    if not np.isfinite(norm) or norm < 1e-9:
        return {"x": 1.1, "y": -1.15, "z": 0.7}
    right = np.array([d[1], -d[0]]) / norm
    return {"x": float(1.6 * right[0]), "y": float(1.6 * right[1]), "z": 0.7}


def _scene_ranges(p: np.ndarray, leader: np.ndarray, slots_xyz: np.ndarray, obs: list) -> dict:
    pts = [p.reshape(-1, 3), leader, slots_xyz.reshape(-1, 3)]
    for tr in obs:
        pts.append(np.column_stack([tr.x, tr.y, tr.z]).astype(float))
    allp = np.vstack(pts)
    lo, hi = np.nanmin(allp, axis=0), np.nanmax(allp, axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1.0)
    lo, hi = lo - pad, hi + pad
    span = hi - lo
    # Keep x-y to scale; stretch a flat z range so the heights stay readable.
    ratio = span / span[:2].max()
    ratio[2] = max(ratio[2], 0.35)
    return {
        "xaxis": {"range": [float(lo[0]), float(hi[0])], "title": {"text": "x (m)"}},
        "yaxis": {"range": [float(lo[1]), float(hi[1])], "title": {"text": "y (m)"}},
        "zaxis": {"range": [float(lo[2]), float(hi[2])], "title": {"text": "z (m)"}, "nticks": 5},
        "aspectmode": "manual",
        "camera": {"eye": _eye(leader)},
        "aspectratio": {"x": float(ratio[0]), "y": float(ratio[1]), "z": float(ratio[2])},
    }


def replay_figure(
    traj: Trajectory,
    obstacles: Any = None,
    *,
    title: str = "",
    max_frames: int = 150,
    trail_frames: int = 25,
    height_px: int = 640,
) -> go.Figure:
    """Animated 3-D replay of one trajectory.

    Parameters
    ----------
    traj : the run; ``p (T,N,3)``, ``leader_p (T,3)``, ``slots (S,3)``,
        ``slot_of (T,N)``, ``alive (T,N)`` are used. Lost vehicles disappear.
    obstacles : :class:`dpafsa.fields.ObstacleSet` (or any object with its
        geometry attributes), or None.
    title : figure title.
    max_frames : at most this many animation frames, evenly spaced in time
        (the first and last sample are always included), >= 2.
    trail_frames : length of each UAV's trail, in frames.
    height_px : figure height in pixels (the width follows the page).

    Returns
    -------
    A plotly figure with frames named by sample index, a time slider and
    play / pause buttons (traces listed in the module docstring).
    """
    p = np.asarray(traj.p, dtype=float)
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"traj.p: expected shape (T, N, 3), got {p.shape}")
    t = np.asarray(traj.t, dtype=float)
    alive = np.asarray(traj.alive, dtype=bool)
    slot_of = np.asarray(traj.slot_of)
    leader = np.asarray(traj.leader_p, dtype=float)
    slots = np.asarray(traj.slots, dtype=float)
    n = p.shape[1]
    idx = _frame_indices(len(t), int(max_frames))
    ps, alive_s, slot_s = p[idx], alive[idx], slot_of[idx]
    slots_xyz = leader[idx][:, None, :] + slots[None, :, :]  # (F, S, 3)

    colour_range = {"cmin": 0, "cmax": max(n - 1, 1), "colorscale": _COLOURSCALE}
    k0 = 0
    trail = go.Scatter3d(
        mode="lines",
        name="trails",
        hoverinfo="skip",
        connectgaps=False,
        showlegend=False,
        **_trail_trace_data(ps, alive_s, k0, trail_frames),
    )
    trail.line.update(width=5, **colour_range)
    uavs = go.Scatter3d(
        mode="markers",
        name="UAVs",
        hovertemplate="%{text}<br>(%{x:.1f}, %{y:.1f}, %{z:.1f})<extra></extra>",
        marker={"size": 5, "color": list(range(n)), **colour_range, "line": {"width": 1}},
        **_uav_trace_data(ps, alive_s, slot_s, k0),
    )
    lead = go.Scatter3d(
        mode="markers",
        name="leader",
        marker={"size": 6, "color": "black", "symbol": "diamond"},
        **_point(leader[idx[k0]]),
    )
    slot_tr = go.Scatter3d(
        mode="markers",
        name="slots",
        marker={"size": 4, "color": "rgba(0,0,0,0)", "symbol": "square", "line": {"width": 2}},
        **_point(slots_xyz[k0]),
    )
    leader_path = go.Scatter3d(
        mode="lines",
        name="leader path",
        line={"color": "black", "width": 2, "dash": "dash"},
        hoverinfo="skip",
        **_point(leader[idx]),
    )
    full = np.array(ps.transpose(1, 0, 2))
    full[~alive_s.T] = np.nan
    full_xyz = _polyline(full)
    paths = go.Scatter3d(
        mode="lines",
        name="full paths",
        opacity=0.3,
        # plotly.js cannot draw a legend symbol for a colour-scaled line (warns, draws black).
        showlegend=False,
        hoverinfo="skip",
        connectgaps=False,
        x=_f32(full_xyz[:, 0]),
        y=_f32(full_xyz[:, 1]),
        z=_f32(full_xyz[:, 2]),
        line={"width": 2, "color": np.repeat(np.arange(n), len(idx) + 1).tolist(), **colour_range},
    )
    obs = obstacle_traces(obstacles)
    fig = go.Figure(data=[trail, uavs, lead, slot_tr, leader_path, paths, *obs])

    frames = []
    for f in range(len(idx)):
        frames.append(
            go.Frame(
                name=str(f),
                traces=list(ANIMATED_TRACES),
                data=[
                    go.Scatter3d(**_trail_trace_data(ps, alive_s, f, trail_frames)),
                    go.Scatter3d(**_uav_trace_data(ps, alive_s, slot_s, f)),
                    go.Scatter3d(**_point(leader[idx[f]])),
                    go.Scatter3d(**_point(slots_xyz[f])),
                ],
            )
        )
    fig.frames = frames
    anim = {
        "mode": "immediate",
        "frame": {"duration": 60, "redraw": True},
        "transition": {"duration": 0},
    }
    steps = [
        {
            "method": "animate",
            "label": f"{t[i]:.1f}",
            "args": [[str(f)], anim],
        }
        for f, i in enumerate(idx)
    ]
    fig.update_layout(
        title={"text": title},
        height=height_px,
        # The bottom margin holds the play buttons and the time slider.
        margin={"l": 0, "r": 0, "t": 40, "b": 120},
        scene=_scene_ranges(ps, leader[idx], slots_xyz, obs),
        legend={"x": 0.01, "y": 0.98},
        updatemenus=[
            {
                "type": "buttons",
                "direction": "left",
                "x": 0.0,
                "y": 0.0,
                "xanchor": "left",
                "yanchor": "top",
                "pad": {"t": 10, "r": 10},
                "showactive": False,
                "buttons": [
                    {
                        "label": "\u25b6 play",
                        "method": "animate",
                        "args": [None, {**anim, "fromcurrent": True}],
                    },
                    {"label": "\u275a\u275a pause", "method": "animate", "args": [[None], anim]},
                ],
            }
        ],
        sliders=[
            {
                "active": 0,
                "x": 0.17,
                "y": 0.0,
                "len": 0.83,
                "xanchor": "left",
                "yanchor": "top",
                "pad": {"t": 10},
                "currentvalue": {"prefix": "t = ", "suffix": " s"},
                "steps": steps,
            }
        ],
    )
    return fig


def write_replay_html(
    path: str | Path,
    traj: Trajectory,
    obstacles: Any = None,
    *,
    title: str = "",
    max_frames: int = 150,
) -> Path:
    """Write :func:`replay_figure` as one offline HTML file (plotly.js inline, no CDN)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = replay_figure(traj, obstacles, title=title, max_frames=max_frames)
    fig.write_html(path, include_plotlyjs=True, full_html=True, auto_play=False)
    return path
