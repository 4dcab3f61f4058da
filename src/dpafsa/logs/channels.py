"""The channels of a dpafsa log: ONE definition, used by the MCAP writer and the live view.

:class:`SwarmChannels` creates the channels in a ``foxglove.Context`` and turns
one sample of a run (positions, slots, errors, ...) into Foxglove messages.
Whatever sink is attached to the context receives them: an MCAP file
(:func:`dpafsa.logs.record.write_run_mcap`) or a Foxglove WebSocket server
(:class:`dpafsa.logs.live.LivePublisher`), so a file and a live view carry the
same topics, schemas and messages.

Frames: ``world`` is the scenario's local ENU frame [m]; ``leader`` (the
virtual leader) and ``uav0`` ... ``uav{N-1}`` are translated from ``world``
with the identity rotation (the double-integrator vehicles have no attitude).

Topics (see docs/looking-at-runs.md):

``/tf`` (foxglove.FrameTransforms)
    every sample: world -> leader, world -> uav<i>.
``/scene/obstacles`` (foxglove.SceneUpdate)
    the scenario's obstacles (spheres, vertical cylinders, boxes) in ``world``;
    once (and again to a live client that subscribes).
``/scene/swarm`` (foxglove.SceneUpdate)
    one entity per vehicle (a sphere locked to frame uav<i>, grey once lost),
    the leader (a cube locked to ``leader``) and the occupied slots (translucent
    cubes at their offsets in ``leader``); logged at the first sample and
    whenever the assignment or the set of vehicles alive changes.
``/swarm/series`` (JSON)
    every sample: ``t_s``, ``E_m`` (RMS formation error over the vehicles
    alive), ``e_m`` (per-vehicle slot error, null once lost), ``speed_mps``
    (|v|), ``n_alive``.
``/allocation`` (JSON)
    at the first sample and at every change of the assignment: ``slot_of``,
    the vehicles whose slot changed, ``alive``.
``/control/activity`` (JSON)
    at the first sample and whenever it changes: per-vehicle ``saturated``
    (|u| at a_max), and ``escape_active`` / ``safety_modified`` when the caller
    has them (null otherwise).

Log times and message timestamps are simulation time, ``t_ns = round(t_s * 1e9)``
(so a file starts at the epoch, 1970-01-01T00:00:00Z).
"""

from __future__ import annotations

import numpy as np
import orjson
from foxglove import Channel, Context
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

__all__ = [
    "TOPICS",
    "WORLD_FRAME",
    "SwarmChannels",
    "log_time_ns",
    "series_columns",
    "series_fields",
    "encode_json",
]

WORLD_FRAME = "world"
LEADER_FRAME = "leader"

#: topic -> schema name, in the order the channels are created.
TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene/obstacles": "foxglove.SceneUpdate",
    "/scene/swarm": "foxglove.SceneUpdate",
    "/swarm/series": "dpafsa.SwarmSeries",
    "/allocation": "dpafsa.AllocationEvent",
    "/control/activity": "dpafsa.ControlActivity",
}

#: Topics whose messages are state, not stream: a live client that subscribes late
#: is sent the latest one again.
LATCHED_TOPICS = ("/scene/obstacles", "/scene/swarm", "/allocation", "/control/activity")

_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": {"type": ["number", "null"]}}
_INTS = {"type": "array", "items": {"type": "integer"}}
_BOOLS = {"type": ["array", "null"], "items": {"type": "boolean"}}


def _schema(name: str, props: dict) -> dict:
    return {"title": name, "type": "object", "properties": props}


_JSON_SCHEMAS = {
    "/swarm/series": {
        "t_s": _NUM,
        "E_m": {"type": ["number", "null"]},
        "e_m": _NUMS,
        "speed_mps": _NUMS,
        "n_alive": {"type": "integer"},
    },
    "/allocation": {
        "t_s": _NUM,
        "slot_of": _INTS,
        "changed": _INTS,
        "n_changed": {"type": "integer"},
        "alive": _BOOLS,
    },
    "/control/activity": {
        "t_s": _NUM,
        "saturated": _BOOLS,
        "escape_active": _BOOLS,
        "safety_modified": _BOOLS,
    },
}

#: Display size of a vehicle sphere [m]: the collision radius of the paper's
#: vehicles (0.06 m) would be invisible in a 300 m scene; documented, not physical.
VEHICLE_SIZE_M = 1.0
#: Display edge of a slot marker and of the leader cube [m].
SLOT_SIZE_M = 0.6
#: |u| >= a_max * SATURATION_RATIO counts as saturated (the input is clipped to a_max).
SATURATION_RATIO = 1.0 - 1e-9

_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_BLUE = Color(r=0.12, g=0.47, b=0.71, a=1.0)
_GREY = Color(r=0.5, g=0.5, b=0.5, a=0.6)
_ORANGE = Color(r=1.0, g=0.5, b=0.05, a=1.0)
_GREEN = Color(r=0.17, g=0.63, b=0.17, a=0.35)
_RED = Color(r=0.84, g=0.15, b=0.16, a=0.5)
_WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)


def log_time_ns(t_s: float) -> int:
    """Log time of a sample at simulation time ``t_s`` [s]: ``round(t_s * 1e9)`` ns."""
    return int(round(float(t_s) * 1e9))


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _pose(x: float, y: float, z: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_IDENTITY)


def encode_json(doc) -> bytes:
    """A JSON message: numpy arrays and scalars as numbers, NaN as null (orjson)."""
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


class SwarmChannels:
    """The channels of one swarm in a ``foxglove.Context``, and the messages of one sample.

    Parameters
    ----------
    context : foxglove.Context
        Where the channels are created; attach the sinks (an MCAP writer, a
        WebSocket server) to the same context.
    n_vehicles : int
        N; the frames ``uav0`` ... ``uav{N-1}``.
    slots : (S, 3) float64
        Slot offsets from the leader [m] (``Trajectory.slots``; ``slot_of``
        indexes it).
    obstacles : ObstacleSet or None
        Drawn on ``/scene/obstacles``.
    a_max_mps2 : float or None
        Input bound, for the ``saturated`` flags (None: not reported).
    """

    def __init__(
        self,
        context: Context,
        *,
        n_vehicles: int,
        slots: np.ndarray,
        obstacles=None,
        a_max_mps2: float | None = None,
    ) -> None:
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles: must be >= 1, got {n_vehicles}")
        slots = np.asarray(slots, dtype=np.float64)
        if slots.ndim != 2 or slots.shape[1] != 3:
            raise ValueError(f"slots: expected shape (S, 3), got {slots.shape}")
        self.n = int(n_vehicles)
        self.slots = slots
        self.obstacles = obstacles
        self.a_max_mps2 = a_max_mps2
        self.frames = [f"uav{i}" for i in range(self.n)]
        self._tf_frames = [LEADER_FRAME, *self.frames]  # the order of a /tf message
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.scene_obstacles = SceneUpdateChannel("/scene/obstacles", context=context)
        self.scene_swarm = SceneUpdateChannel("/scene/swarm", context=context)
        self.json = {
            topic: Channel(topic, schema=_schema(TOPICS[topic], props), context=context)
            for topic, props in _JSON_SCHEMAS.items()
        }
        self._slot_of: np.ndarray | None = None
        self._alive: np.ndarray | None = None
        self._activity: bytes | None = None
        self._last: dict[str, tuple] = {}  # latched topic -> (message, log time)

    # -- channels -----------------------------------------------------------------
    def channels(self) -> list:
        """Every channel, in :data:`TOPICS` order."""
        return [self.tf, self.scene_obstacles, self.scene_swarm, *self.json.values()]

    def close(self) -> None:
        """Close the channels (a live server unadvertises them)."""
        for ch in self.channels():
            ch.close()

    def _log(self, topic: str, msg, t_ns: int) -> None:
        ch = (
            self.json.get(topic)
            or {
                "/scene/obstacles": self.scene_obstacles,
                "/scene/swarm": self.scene_swarm,
            }[topic]
        )
        if topic in self.json and not isinstance(msg, bytes):
            msg = encode_json(msg)
        ch.log(msg, log_time=t_ns)
        self._last[topic] = (msg, t_ns)

    def relog_latched(self) -> None:
        """Log the latest message of every latched topic again (for a late subscriber)."""
        for topic, (msg, t_ns) in list(self._last.items()):
            self._log(topic, msg, t_ns)

    # -- messages -----------------------------------------------------------------
    def log_obstacles(self, t_ns: int = 0) -> None:
        """``/scene/obstacles``: one entity ``obstacles`` in ``world``."""
        obs, stamp = self.obstacles, _stamp(t_ns)
        spheres, cylinders, cubes = [], [], []
        if obs is not None:
            for c, r in zip(obs.spheres_c.tolist(), obs.spheres_r.tolist(), strict=True):
                d = 2.0 * r
                spheres.append(
                    SpherePrimitive(pose=_pose(*c), size=Vector3(x=d, y=d, z=d), color=_RED)
                )
            for (cx, cy), r, z0, z1 in zip(
                obs.cyl_c.tolist(),
                obs.cyl_r.tolist(),
                obs.cyl_z0.tolist(),
                obs.cyl_z1.tolist(),
                strict=True,
            ):
                cylinders.append(
                    CylinderPrimitive(
                        pose=_pose(cx, cy, 0.5 * (z0 + z1)),
                        size=Vector3(x=2.0 * r, y=2.0 * r, z=z1 - z0),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_RED,
                    )
                )
            for lo, hi in zip(obs.box_lo.tolist(), obs.box_hi.tolist(), strict=True):
                mid = [0.5 * (a + b) for a, b in zip(lo, hi, strict=True)]
                size = Vector3(x=hi[0] - lo[0], y=hi[1] - lo[1], z=hi[2] - lo[2])
                cubes.append(CubePrimitive(pose=_pose(*mid), size=size, color=_RED))
        ent = SceneEntity(
            timestamp=stamp,
            frame_id=WORLD_FRAME,
            id="obstacles",
            spheres=spheres,
            cylinders=cylinders,
            cubes=cubes,
        )
        self._log("/scene/obstacles", SceneUpdate(entities=[ent]), t_ns)

    def _log_swarm_scene(self, t_ns: int, slot_of: np.ndarray, alive: np.ndarray) -> None:
        stamp = _stamp(t_ns)
        ents = []
        size = Vector3(x=VEHICLE_SIZE_M, y=VEHICLE_SIZE_M, z=VEHICLE_SIZE_M)
        for i, frame in enumerate(self.frames):
            colour = _BLUE if alive[i] else _GREY
            ents.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=frame,
                    id=f"uav/{i}",
                    frame_locked=True,
                    spheres=[SpherePrimitive(pose=_pose(0, 0, 0), size=size, color=colour)],
                    texts=[
                        TextPrimitive(
                            pose=_pose(0.0, 0.0, VEHICLE_SIZE_M),
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=_WHITE,
                            text=f"{i}" if slot_of[i] < 0 else f"{i}->{int(slot_of[i])}",
                        )
                    ],
                )
            )
        cube = Vector3(x=SLOT_SIZE_M, y=SLOT_SIZE_M, z=SLOT_SIZE_M)
        occupied = sorted({int(s) for s, a in zip(slot_of, alive, strict=True) if a and s >= 0})
        slot_cubes = [
            CubePrimitive(pose=_pose(*self.slots[s].tolist()), size=cube, color=_GREEN)
            for s in occupied
        ]
        ents.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=LEADER_FRAME,
                id="leader",
                frame_locked=True,
                cubes=[CubePrimitive(pose=_pose(0, 0, 0), size=cube, color=_ORANGE)],
            )
        )
        ents.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=LEADER_FRAME,
                id="slots",
                frame_locked=True,
                cubes=slot_cubes,
            )
        )
        self._log("/scene/swarm", SceneUpdate(entities=ents), t_ns)

    def log_sample(
        self,
        t_s: float,
        p: np.ndarray,
        leader_p: np.ndarray,
        slot_of: np.ndarray,
        alive: np.ndarray,
        series: dict,
        *,
        p_list: list | None = None,
        saturated: np.ndarray | None = None,
        escape_active: np.ndarray | None = None,
        safety_modified: np.ndarray | None = None,
    ) -> None:
        """Log one sample on every topic that has something new.

        Parameters
        ----------
        t_s : simulation time [s]; the log time is :func:`log_time_ns` of it.
        p : (N, 3) float64 positions [m] in ``world``.
        leader_p : (3,) float64 leader position [m].
        slot_of : (N,) int64 slot of each vehicle (-1 once lost).
        alive : (N,) bool.
        series : the ``/swarm/series`` fields other than ``t_s`` (``E_m``,
            ``e_m``, ``speed_mps``, ``n_alive``; numbers or numpy arrays).
        p_list : ``p.tolist()`` if the caller has it already (a speed-up).
        saturated, escape_active, safety_modified : (N,) bool or None, for
            ``/control/activity`` (logged when one of them changes).
        """
        t_ns = log_time_ns(t_s)
        stamp = _stamp(t_ns)
        rows = p.tolist() if p_list is None else p_list
        tfs = [
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=frame,
                translation=Vector3(x=x, y=y, z=z),
                rotation=_IDENTITY,
            )
            for frame, (x, y, z) in zip(self._tf_frames, [leader_p.tolist(), *rows], strict=True)
        ]
        self.tf.log(FrameTransforms(transforms=tfs), log_time=t_ns)
        self._log("/swarm/series", {"t_s": float(t_s), **series}, t_ns)
        slot_of = np.asarray(slot_of, dtype=np.int64)
        alive = np.asarray(alive, dtype=bool)
        first = self._slot_of is None
        slot_changed = first or slot_of.tobytes() != self._slot_of.tobytes()
        alive_changed = first or alive.tobytes() != self._alive.tobytes()
        if first:
            self.log_obstacles(t_ns)
        if slot_changed or alive_changed:
            self._log_swarm_scene(t_ns, slot_of, alive)
        if slot_changed:
            changed = np.arange(self.n) if first else np.flatnonzero(slot_of != self._slot_of)
            self._log(
                "/allocation",
                {
                    "t_s": float(t_s),
                    "slot_of": slot_of.tolist(),
                    "changed": changed.tolist(),
                    "n_changed": int(changed.size),
                    "alive": alive.tolist(),
                },
                t_ns,
            )
        activity = (saturated, escape_active, safety_modified)
        key = b"|".join(
            b"-" if a is None else np.asarray(a, dtype=bool).tobytes() for a in activity
        )
        if key != self._activity:
            names = ("saturated", "escape_active", "safety_modified")
            doc = {"t_s": float(t_s)}
            for name, a in zip(names, activity, strict=True):
                doc[name] = None if a is None else np.asarray(a, dtype=bool).tolist()
            self._log("/control/activity", doc, t_ns)
            self._activity = key
        self._slot_of = slot_of.copy()
        self._alive = alive.copy()

    def saturated(self, u: np.ndarray) -> np.ndarray | None:
        """(..., N) bool: |u_i| at the input bound (None when a_max is unknown)."""
        if self.a_max_mps2 is None:
            return None
        return np.linalg.norm(u, axis=-1) >= self.a_max_mps2 * SATURATION_RATIO


def series_fields(p, v, leader_p, slots, slot_of, alive) -> dict[str, np.ndarray]:
    """The ``/swarm/series`` fields of one sample or many (any leading axes).

    ``E_m`` (RMS of ``e_m`` over the vehicles that have one,
    ``dpafsa.metrics.rms_error``), ``e_m`` (per-vehicle slot error,
    ``dpafsa.metrics.slot_error_vectors``; NaN, written as null, for a vehicle
    lost or without a slot), ``speed_mps`` (|v|) and ``n_alive``. No
    validation: a live loop's odd frame (NaN, no slot yet) gives nulls, not an
    exception.
    """
    from dpafsa.metrics import rms_error, slot_error_vectors

    e = np.linalg.norm(slot_error_vectors(p, leader_p, slots, slot_of, alive), axis=-1)
    return {
        "E_m": rms_error(e)[()],  # [()]: a 0-d result becomes a scalar
        "e_m": e,
        "speed_mps": np.linalg.norm(v, axis=-1),
        "n_alive": np.count_nonzero(alive, axis=-1),
    }


def series_columns(traj) -> dict[str, np.ndarray]:
    """:func:`series_fields` of every sample of a validated trajectory (leading axis T).

    E_m and e_m equal ``dpafsa.metrics.formation_error(traj)`` bit for bit.
    """
    from dpafsa.metrics import check_trajectory

    check_trajectory(traj)
    return series_fields(traj.p, traj.v, traj.leader_p, traj.slots, traj.slot_of, traj.alive)
