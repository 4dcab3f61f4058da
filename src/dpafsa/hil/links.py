"""Connection strings, socket transports and the fault-injecting channel.

Port layouts (vehicle index i = 0..N-1, system id i+1):

===============  ==================================  ==============================
profile          companion side (``hil fly``)        autopilot side (``hil sim``)
===============  ==================================  ==============================
``px4``          listens UDP ``host:14540+i``        binds UDP ``14580+i``, sends to 14540+i
``ardupilot``    listens UDP ``host:14550+10i``      sends to 14550+10i (ephemeral port)
``ardupilot-tcp`` connects TCP ``host:5760+10i``     listens TCP ``5760+10i``
===============  ==================================  ==============================

These are the PX4 multi-vehicle SITL offboard ports (``mavlink start -u
14580+i -o 14540+i``) and the ArduPilot SITL instance ports (``-I i``: TCP
5760+10i, MAVProxy UDP output 14550+10i).  Explicit connection strings
follow MAVSDK's URLs: ``udpin://HOST:PORT`` (listen), ``udpout://HOST:PORT``
(send to), ``tcp://HOST:PORT`` (connect), and ``tcpin://HOST:PORT`` (listen).
The legacy ``udp://[HOST]:PORT`` means listen, as in MAVSDK < 2 and pymavlink.
"""

from __future__ import annotations

import abc
import errno
import heapq
import socket
from dataclasses import dataclass, replace

import numpy as np

PROFILES = ("px4", "ardupilot")
_LAYOUTS = {
    # name: (default companion base port, step per vehicle, kind on the companion side)
    "px4": (14540, 1, "udpin"),
    "ardupilot": (14550, 10, "udpin"),
    "ardupilot-tcp": (5760, 10, "tcp"),
}
#: PX4 SITL's own UDP port is the companion port + 40 (14580 + i).
PX4_AUTOPILOT_PORT_OFFSET = 40
_KINDS = ("udpin", "udpout", "tcp", "tcpin")
MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class LinkSpec:
    """One MAVLink link endpoint as seen from the side that opens it.

    kind : ``udpin`` (bind host:port, reply to the sender), ``udpout`` (send to
        host:port from an ephemeral port), ``tcp`` (connect), ``tcpin`` (listen).
    """

    kind: str
    host: str
    port: int

    def url(self) -> str:
        return f"{self.kind}://{self.host}:{self.port}"


def _parse_hostport(rest: str, default_host: str, original: str) -> tuple[str, int | None]:
    if rest.startswith("[") and "]" in rest:  # [::1]:port
        host, _, tail = rest[1:].partition("]")
        port_s = tail[1:] if tail.startswith(":") else ""
    elif ":" in rest:
        host, _, port_s = rest.rpartition(":")
    else:
        host, port_s = rest, ""
    host = host or default_host
    if port_s == "":
        return host, None
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"bad port {port_s!r} in connection string {original!r}") from None
    if not (1 <= port <= 65535):
        raise ValueError(f"port {port} out of range 1..65535 in connection string {original!r}")
    return host, port


def layout_links(
    name: str, n: int, *, host: str = "127.0.0.1", base_port: int | None = None
) -> list[LinkSpec]:
    """Companion-side links of a named port layout for ``n`` vehicles."""
    if name not in _LAYOUTS:
        raise ValueError(f"unknown port layout {name!r}; known: {', '.join(_LAYOUTS)}")
    if n < 1:
        raise ValueError(f"number of vehicles must be >= 1, got {n}")
    base, step, kind = _LAYOUTS[name]
    base = base if base_port is None else int(base_port)
    last = base + step * (n - 1) + (PX4_AUTOPILOT_PORT_OFFSET if name == "px4" else 0)
    if base < 1 or last > 65535:
        raise ValueError(f"layout {name!r} with base port {base} and {n} vehicles leaves 1..65535")
    return [LinkSpec(kind, host, base + step * i) for i in range(n)]


def parse_connections(urls: list[str] | tuple[str, ...] | str, n: int) -> list[LinkSpec]:
    """Parse ``--connect`` values into one :class:`LinkSpec` per vehicle.

    Parameters
    ----------
    urls : layout names (``px4``, ``px4://HOST:BASE``, ``ardupilot``,
        ``ardupilot-tcp``...) or explicit URLs, possibly comma-separated;
        explicit URLs must add up to exactly ``n``.
    n : number of vehicles of the scenario.
    """
    if isinstance(urls, str):
        urls = [urls]
    items = [s.strip() for u in urls for s in str(u).split(",") if s.strip()]
    if not items:
        items = ["px4"]
    layouts = [s for s in items if s.partition("://")[0] in _LAYOUTS]
    if layouts:
        if len(items) != 1:
            raise ValueError(
                f"a port layout ({layouts[0]!r}) cannot be combined with other connection strings"
            )
        name, sep, rest = items[0].partition("://")
        host, port = _parse_hostport(rest, "127.0.0.1", items[0]) if sep else ("127.0.0.1", None)
        return layout_links(name, n, host=host, base_port=port)
    specs = []
    for s in items:
        scheme, sep, rest = s.partition("://")
        if not sep:
            raise ValueError(
                f"bad connection string {s!r}: expected a layout ({', '.join(_LAYOUTS)}) "
                f"or SCHEME://HOST:PORT with SCHEME in {', '.join(_KINDS)}"
            )
        if scheme == "udp":  # legacy MAVSDK/pymavlink meaning: listen
            scheme = "udpin"
        if scheme not in _KINDS:
            raise ValueError(f"unknown scheme {scheme!r} in {s!r}; known: {', '.join(_KINDS)}, udp")
        host, port = _parse_hostport(rest, "0.0.0.0" if scheme in ("udpin", "tcpin") else "", s)
        if not host:
            raise ValueError(f"connection string {s!r} needs a host")
        if port is None:
            raise ValueError(f"connection string {s!r} needs a port")
        specs.append(LinkSpec(scheme, host, port))
    if len(specs) != n:
        raise ValueError(f"{len(specs)} connection strings given for {n} vehicles")
    return specs


def autopilot_links(
    profile: str,
    n: int,
    *,
    host: str = "127.0.0.1",
    base_port: int | None = None,
    transport: str = "udp",
) -> list[tuple[LinkSpec, tuple[str, int] | None]]:
    """Simulator-side endpoints: (what vehicle i opens, where it sends first).

    ``base_port`` is the *companion* base port of the layout, so that
    ``hil sim --base-port B`` pairs with ``hil fly --connect px4://HOST:B``.
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; known: {', '.join(PROFILES)}")
    if transport not in ("udp", "tcp"):
        raise ValueError(f"unknown transport {transport!r}; known: udp, tcp")
    if profile == "px4" and transport == "tcp":
        raise ValueError("the px4 profile has no TCP port layout; use --transport udp")
    layout = "px4" if profile == "px4" else ("ardupilot" if transport == "udp" else "ardupilot-tcp")
    comp = layout_links(layout, n, host=host, base_port=base_port)
    out: list[tuple[LinkSpec, tuple[str, int] | None]] = []
    for spec in comp:
        if layout == "px4":
            out.append(
                (LinkSpec("udpin", host, spec.port + PX4_AUTOPILOT_PORT_OFFSET), (host, spec.port))
            )
        elif layout == "ardupilot":
            out.append((LinkSpec("udpin", host, 0), (host, spec.port)))
        else:
            out.append((LinkSpec("tcpin", host, spec.port), None))
    return out


# ---------------------------------------------------------------------------- transports
class Transport(abc.ABC):
    """A non-blocking byte transport.  ``stream`` tells datagram from stream semantics."""

    stream = False

    @abc.abstractmethod
    def fileno(self) -> int: ...

    @abc.abstractmethod
    def send(self, data: bytes) -> bool: ...

    @abc.abstractmethod
    def recv(self) -> list[tuple[bytes, object]]: ...

    def set_peer(self, addr: object) -> None:  # noqa: B027 - optional hook, default no-op
        """Remember where replies go (UDP); ignored by TCP."""

    def poll(self) -> None:  # noqa: B027 - optional hook, default no-op
        """Housekeeping (accept/reconnect for TCP)."""

    @abc.abstractmethod
    def close(self) -> None: ...


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


class UdpTransport(Transport):
    """UDP socket bound to ``bind`` that sends to a fixed or learnt peer."""

    def __init__(self, bind: tuple[str, int], peer: tuple[str, int] | None = None) -> None:
        self.sock = socket.socket(_family(bind[0]), socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror}") from None
        self.peer = peer
        self.send_errors = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def set_peer(self, addr: object) -> None:
        self.peer = addr  # type: ignore[assignment]

    def send(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
            return True
        except OSError:
            # ECONNREFUSED (nobody listening yet), ENOBUFS, ...: a lost datagram, as on a radio
            self.send_errors += 1
            return False

    def recv(self) -> list[tuple[bytes, object]]:
        out = []
        for _ in range(1024):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable reported on a later call
                continue
            out.append((data, addr))
        return out

    def close(self) -> None:
        self.sock.close()


class TcpClientTransport(Transport):
    """TCP client that (re)connects to ``host:port`` as needed."""

    stream = True

    def __init__(self, host: str, port: int) -> None:
        self.addr = (host, port)
        self.sock: socket.socket | None = None
        self.connected = False
        self.reconnects = 0
        self._connect()

    def _connect(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = socket.socket(_family(self.addr[0]), socket.SOCK_STREAM)
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.connected = False
        err = self.sock.connect_ex(self.addr)
        if err == 0:
            self.connected = True
        elif err not in (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
            self.sock.close()
            self.sock = None

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def poll(self) -> None:
        if self.sock is None:
            self.reconnects += 1
            self._connect()
            return
        if not self.connected:
            err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    self.sock.getpeername()
                    self.connected = True
                except OSError:
                    pass
            elif err not in (errno.EINPROGRESS, errno.EALREADY):
                self.sock.close()
                self.sock = None

    def send(self, data: bytes) -> bool:
        if self.sock is None or not self.connected:
            return False
        try:
            self.sock.sendall(data)
            return True
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self.sock.close()
            self.sock = None
            return False

    def recv(self) -> list[tuple[bytes, object]]:
        if self.sock is None or not self.connected:
            return []
        out = []
        for _ in range(256):
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self.sock.close()
                self.sock = None
                self.connected = False
                break
            out.append((data, self.addr))
        return out

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


class TcpServerTransport(Transport):
    """TCP server accepting one client at a time (as ArduPilot SITL's SERIAL0)."""

    stream = True

    def __init__(self, host: str, port: int) -> None:
        self.lsock = socket.socket(_family(host), socket.SOCK_STREAM)
        self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.lsock.setblocking(False)
        try:
            self.lsock.bind((host, port))
            self.lsock.listen(1)
        except OSError as exc:
            self.lsock.close()
            raise ValueError(f"cannot listen on TCP {host}:{port}: {exc.strerror}") from None
        self.client: socket.socket | None = None
        self.accepts = 0

    def fileno(self) -> int:
        return self.client.fileno() if self.client is not None else self.lsock.fileno()

    def poll(self) -> None:
        try:
            c, _ = self.lsock.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if self.client is not None:
            self.client.close()
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = c
        self.accepts += 1

    def send(self, data: bytes) -> bool:
        if self.client is None:
            return False
        try:
            self.client.sendall(data)
            return True
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self.client.close()
            self.client = None
            return False

    def recv(self) -> list[tuple[bytes, object]]:
        self.poll()
        if self.client is None:
            return []
        out = []
        for _ in range(256):
            try:
                data = self.client.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self.client.close()
                self.client = None
                break
            out.append((data, "tcp-client"))
        return out

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        self.lsock.close()


def open_transport(spec: LinkSpec, peer: tuple[str, int] | None = None) -> Transport:
    """Open the socket for one :class:`LinkSpec`."""
    if spec.kind == "udpin":
        return UdpTransport((spec.host, spec.port), peer)
    if spec.kind == "udpout":
        loopback = spec.host in ("127.0.0.1", "localhost", "::1")
        bind_host = spec.host if loopback else ("::" if ":" in spec.host else "0.0.0.0")
        return UdpTransport((bind_host, 0), (spec.host, spec.port))
    if spec.kind == "tcp":
        return TcpClientTransport(spec.host, spec.port)
    if spec.kind == "tcpin":
        return TcpServerTransport(spec.host, spec.port)
    raise ValueError(f"unknown link kind {spec.kind!r}")


# ---------------------------------------------------------------------------- faults
@dataclass(frozen=True)
class FaultSpec:
    """Impairments of one link, in the simulator's (vehicle) time.

    latency_s : one-way delay added to every datagram [s].
    jitter_s : standard deviation of a half-normal extra delay [s].
    loss : probability that a datagram is lost.
    duplicate : probability that a datagram is delivered twice.
    reorder : probability that a datagram is held back by ``reorder_delay_s``
        so that later ones overtake it.
    drop_at_s, restore_at_s : the link is down (everything lost) for
        ``drop_at_s <= t < restore_at_s`` (``restore_at_s=None``: for good).
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.03
    drop_at_s: float | None = None
    restore_at_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} must be in [0, 10] s, got {v}")
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if self.drop_at_s is not None and not (np.isfinite(self.drop_at_s) and self.drop_at_s >= 0):
            raise ValueError(f"drop_at_s must be >= 0, got {self.drop_at_s}")
        if self.restore_at_s is not None:
            if self.drop_at_s is None or not self.restore_at_s > self.drop_at_s:
                raise ValueError("restore_at_s needs drop_at_s and must be later than it")

    @property
    def active(self) -> bool:
        return bool(
            self.latency_s
            or self.jitter_s
            or self.loss
            or self.duplicate
            or self.reorder
            or self.drop_at_s is not None
        )

    def down(self, t_s: float) -> bool:
        if self.drop_at_s is None or t_s < self.drop_at_s:
            return False
        return self.restore_at_s is None or t_s < self.restore_at_s

    def with_updates(self, **kw: float | None) -> FaultSpec:
        return replace(self, **kw)


_FAULT_KEYS = {
    "latency": ("latency_s", 1e-3),
    "latency_ms": ("latency_s", 1e-3),
    "jitter": ("jitter_s", 1e-3),
    "jitter_ms": ("jitter_s", 1e-3),
    "loss": ("loss", 1.0),
    "dup": ("duplicate", 1.0),
    "duplicate": ("duplicate", 1.0),
    "reorder": ("reorder", 1.0),
    "drop_at": ("drop_at_s", 1.0),
    "restore_at": ("restore_at_s", 1.0),
}


def parse_link_fault(text: str, base: FaultSpec, n: int) -> tuple[int, FaultSpec]:
    """Parse ``I:key=val,...`` (``latency``/``jitter`` in ms, probabilities, ``drop_at`` in s)."""
    idx_s, sep, body = text.partition(":")
    try:
        idx = int(idx_s)
    except ValueError:
        raise ValueError(
            f"link fault {text!r} must start with a vehicle index, e.g. '2:loss=0.3'"
        ) from None
    if not sep or not (0 <= idx < n):
        raise ValueError(f"link fault {text!r}: vehicle index must be in 0..{n - 1}")
    kw: dict[str, float] = {}
    for item in body.split(","):
        if not item.strip():
            continue
        k, eq, v = item.partition("=")
        k = k.strip().replace("-", "_")
        if not eq or k not in _FAULT_KEYS:
            raise ValueError(
                f"link fault {text!r}: unknown key {k!r}; known: {', '.join(sorted(_FAULT_KEYS))}"
            )
        field, scale = _FAULT_KEYS[k]
        try:
            kw[field] = float(v) * scale
        except ValueError:
            raise ValueError(f"link fault {text!r}: value of {k!r} is not a number") from None
    return idx, base.with_updates(**kw)


def parse_at(text: str, n: int, what: str) -> tuple[int, float, float | None]:
    """Parse ``I@T`` or ``I@T:T_END`` (vehicle index, times in vehicle seconds)."""
    idx_s, sep, times = text.partition("@")
    try:
        idx = int(idx_s)
        t0_s, _, t1_s = times.partition(":")
        t0 = float(t0_s)
        t1 = float(t1_s) if t1_s else None
    except ValueError:
        raise ValueError(f"{what} {text!r} must look like 'I@T' or 'I@T:T_END'") from None
    if not sep or not (0 <= idx < n):
        raise ValueError(f"{what} {text!r}: vehicle index must be in 0..{n - 1}")
    if not (np.isfinite(t0) and t0 >= 0) or (t1 is not None and not t1 > t0):
        raise ValueError(f"{what} {text!r}: times must satisfy 0 <= T < T_END")
    return idx, t0, t1


class FaultyChannel:
    """Delay line with loss, duplication, reordering and link-down windows.

    Time is whatever clock the caller passes (the simulator's vehicle time),
    so the impairments scale with ``--speed`` like everything else.
    """

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self.dropped = 0
        self.down_dropped = 0
        self.duplicated = 0
        self.reordered = 0

    def _delay(self) -> float:
        s = self.spec
        d = s.latency_s
        if s.jitter_s > 0:
            d += abs(float(self.rng.normal(0.0, s.jitter_s)))
        return d

    def submit(self, t_s: float, data: bytes) -> None:
        s = self.spec
        if s.down(t_s):
            self.down_dropped += 1
            return
        if s.loss > 0 and self.rng.random() < s.loss:
            self.dropped += 1
            return
        copies = 1
        if s.duplicate > 0 and self.rng.random() < s.duplicate:
            copies = 2
            self.duplicated += 1
        for _ in range(copies):
            d = self._delay()
            if s.reorder > 0 and self.rng.random() < s.reorder:
                d += s.reorder_delay_s
                self.reordered += 1
            heapq.heappush(self._heap, (t_s + d, self._seq, data))
            self._seq += 1

    def due(self, t_s: float) -> list[bytes]:
        out = []
        h = self._heap
        while h and h[0][0] <= t_s:
            out.append(heapq.heappop(h)[2])
        return out

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def pending(self) -> int:
        return len(self._heap)
