"""A live view: the channels of ``run.mcap`` served over the Foxglove WebSocket protocol.

(And, with ``mcap_path``, recorded to an MCAP file frame by frame, e.g. a HIL flight.)

:class:`LivePublisher` starts a foxglove-sdk WebSocket server on 127.0.0.1
(the Foxglove WebSocket protocol under the subprotocol name ``foxglove.sdk.v1``;
foxglove-sdk 0.30 refuses the older name ``foxglove.websocket.v1``) and publishes one sample per
:meth:`~LivePublisher.publish_frame` call on the channels of
:class:`~dpafsa.logs.channels.SwarmChannels` (the same topics, schemas and
messages as the MCAP writer). Open Foxglove, *Open connection*, *Foxglove
WebSocket*, ``ws://127.0.0.1:8765``.

A control loop calls ``publish_frame`` once per cycle: frames closer together
than ``1 / max_rate_hz`` (wall clock) are skipped, and the call never waits for
a client (the server queues per client and drops the oldest data message when a
slow client's queue is full). :func:`replay` paces a finished run in real time
(``dpafsa run --live``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import foxglove
import numpy as np
from foxglove.websocket import Capability, ServerListener

from dpafsa.logs.channels import LATCHED_TOPICS, SwarmChannels, log_time_ns, series_fields
from dpafsa.types import Trajectory

__all__ = ["DEFAULT_PORT", "LivePublisher", "replay"]

#: Foxglove's default WebSocket port (what the app proposes for a new connection).
DEFAULT_PORT = 8765
#: Loopback only: the view is for the machine that runs the swarm.
HOST = "127.0.0.1"
#: Default publication ceiling [Hz]: the HIL companion's loop rate.
MAX_RATE_HZ = 50.0
#: A frame is skipped if it comes less than this share of ``1 / max_rate_hz`` after the
#: last one published, so a loop running at exactly the ceiling is not thinned by jitter.
RATE_TOLERANCE = 0.9


class _Listener(ServerListener):
    """Marks the latched topics for re-sending when a client subscribes to one."""

    def __init__(self) -> None:
        self.resend = False

    def on_subscribe(self, client, channel) -> None:
        if channel.topic in LATCHED_TOPICS:
            self.resend = True


class LivePublisher:
    """Serve a swarm live on the Foxglove WebSocket protocol.

    Parameters
    ----------
    n_vehicles : int or None
        N, if known: the channels are advertised at once; otherwise at the
        first :meth:`publish_frame` (which fixes N).
    slots : (S, 3) float64
        Slot offsets from the leader [m] (what ``slot_of`` indexes).
    obstacles : ObstacleSet or None
        Drawn on ``/scene/obstacles``.
    a_max_mps2 : float or None
        Input bound, for the ``saturated`` flags (with ``u`` given).
    port : int or None
        TCP port on 127.0.0.1 (default :data:`DEFAULT_PORT`, 8765; 0 picks a
        free one, see :attr:`port`); None: no server (record only).
    mcap_path : path or None
        Also record every published frame to this MCAP file (the same channels
        as ``run.mcap``), e.g. what a HIL companion saw; it appears at
        ``mcap_path`` on :meth:`close` (:class:`~dpafsa.logs.record.McapFile`);
        leaving the ``with`` block on an exception keeps it as
        ``<stem>.partial.mcap``.
    metadata : dict or None
        ``name -> dict`` MCAP metadata records for the recording.
    max_rate_hz : float or None
        Publish at most this often (wall clock); None publishes every call.
    name : str
        Server name shown by Foxglove.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        *,
        slots: np.ndarray,
        n_vehicles: int | None = None,
        obstacles=None,
        a_max_mps2: float | None = None,
        port: int | None = DEFAULT_PORT,
        mcap_path=None,
        metadata: dict | None = None,
        max_rate_hz: float | None = MAX_RATE_HZ,
        name: str = "dpafsa",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if port is not None and not 0 <= int(port) <= 65535:
            raise ValueError(f"port: must be in 0..65535, got {port}")
        if max_rate_hz is not None and not max_rate_hz > 0:
            raise ValueError(f"max_rate_hz: must be > 0 or None, got {max_rate_hz}")
        self.slots = np.asarray(slots, dtype=np.float64)
        self.obstacles = obstacles
        self.a_max_mps2 = a_max_mps2
        self.min_interval_s = 0.0 if max_rate_hz is None else 1.0 / max_rate_hz
        self.clock = clock
        self.context = foxglove.Context()
        self.channels: SwarmChannels | None = None
        self._listener = _Listener()
        self.server = None
        if port is not None:
            try:
                self.server = foxglove.start_server(
                    name=name,
                    host=HOST,
                    port=int(port),
                    context=self.context,
                    capabilities=[Capability.Time],
                    server_listener=self._listener,
                )
            except RuntimeError as exc:  # e.g. the port is taken
                raise ValueError(f"port: cannot serve on {HOST}:{port}: {exc}") from None
        self.recording = None
        if mcap_path is not None:
            from dpafsa.logs.record import McapFile

            try:
                self.recording = McapFile(mcap_path, self.context)
            except BaseException:
                if self.server is not None:
                    self.server.stop()
                raise
            self.recording.write_metadata(metadata or {})
        self._last_wall = -np.inf
        if n_vehicles is not None:
            self._open_channels(int(n_vehicles))
        self.n_published = 0
        self.n_skipped = 0

    @property
    def port(self) -> int | None:
        """The TCP port served (the one chosen when ``port=0``); None without a server."""
        return None if self.server is None else int(self.server.port)

    @property
    def url(self) -> str:
        """``ws://127.0.0.1:<port>``, what to open in Foxglove."""
        return f"ws://{HOST}:{self.port}"

    def _open_channels(self, n: int) -> None:
        self.channels = SwarmChannels(
            self.context,
            n_vehicles=n,
            slots=self.slots,
            obstacles=self.obstacles,
            a_max_mps2=self.a_max_mps2,
        )

    def publish_frame(
        self,
        t_s: float,
        p: np.ndarray,
        v: np.ndarray,
        slot_of: np.ndarray,
        leader_p: np.ndarray,
        *,
        alive: np.ndarray | None = None,
        u: np.ndarray | None = None,
        escape_active: np.ndarray | None = None,
        safety_modified: np.ndarray | None = None,
    ) -> bool:
        """Publish one sample (what the control loop saw this cycle); never blocks.

        Parameters
        ----------
        t_s : float
            The loop's time [s]: simulation or mission time (the log time).
        p, v : (N, 3) float64
            Positions [m] and velocities [m/s] in the local ENU frame.
        slot_of : (N,) int
            Slot of each vehicle (-1: none).
        leader_p : (3,) float64
            Virtual leader position [m].
        alive : (N,) bool, optional
            Vehicles still flying (default all).
        u : (N, 3) float64, optional
            Commanded acceleration [m/s^2], for the ``saturated`` flags.
        escape_active, safety_modified : (N,) bool, optional
            Per-vehicle escape / safety-filter activity, if the loop has it.

        Returns
        -------
        bool
            True if published, False if skipped by the rate ceiling.
        """
        now = self.clock()
        if now - self._last_wall < RATE_TOLERANCE * self.min_interval_s:
            self.n_skipped += 1
            return False
        self._last_wall = now
        p = np.asarray(p, dtype=np.float64)
        n = p.shape[0]
        if self.channels is None:
            self._open_channels(n)
        elif n != self.channels.n:
            raise ValueError(f"p: expected {self.channels.n} vehicles, got {n}")
        alive = np.ones(n, dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
        slot_of = np.asarray(slot_of, dtype=np.int64)
        leader_p = np.asarray(leader_p, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        series = series_fields(p, v, leader_p, self.slots, slot_of, alive)
        if self._listener.resend:
            self._listener.resend = False
            self.channels.relog_latched()
        self.channels.log_sample(
            t_s,
            p,
            leader_p,
            slot_of,
            alive,
            series,
            saturated=None if u is None else self.channels.saturated(np.asarray(u, dtype=float)),
            escape_active=escape_active,
            safety_modified=safety_modified,
        )
        if self.server is not None:
            self.server.broadcast_time(log_time_ns(t_s))
        self.n_published += 1
        return True

    def close(self, *, complete: bool = True) -> None:
        """Stop the server (clients are disconnected) and finish the recording.

        ``complete=False`` keeps the recording as ``<stem>.partial.mcap``.
        """
        if self.channels is not None:
            self.channels.close()
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.recording is not None:
            rec, self.recording = self.recording, None
            if complete:
                rec.commit()
            else:
                rec.abort(keep=True)

    def __enter__(self) -> LivePublisher:
        return self

    def __exit__(self, typ, exc, tb) -> None:
        self.close(complete=typ is None)


def replay(
    publisher: LivePublisher,
    trajectory: Trajectory,
    *,
    speed: float = 1.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Publish a recorded run paced at ``speed`` x real time; returns the frames published.

    Sample k is published when ``(clock() - start) * speed >= t[k]``; samples
    that fall behind the publisher's rate ceiling are skipped by it.
    """
    if not speed > 0:
        raise ValueError(f"speed: must be > 0, got {speed}")
    tr = trajectory
    start = clock()
    sent = 0
    for k in range(tr.t.shape[0]):
        wait = tr.t[k] / speed - (clock() - start)
        if wait > 0:
            sleep(wait)
        sent += publisher.publish_frame(
            float(tr.t[k]),
            tr.p[k],
            tr.v[k],
            tr.slot_of[k],
            tr.leader_p[k],
            alive=tr.alive[k],
            u=tr.u[k],
        )
    return sent
