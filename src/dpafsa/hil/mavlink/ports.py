"""Connection strings and port layouts: which socket each side of a vehicle link opens.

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

:func:`free_base_port` finds a base port whose whole layout (both sides) is
free on 127.0.0.1, for ``hil demo`` and the tests.
"""

from __future__ import annotations

import random
import socket
from dataclasses import dataclass

PROFILES = ("px4", "ardupilot")
_LAYOUTS = {
    # name: (default companion base port, step per vehicle, kind on the companion side)
    "px4": (14540, 1, "udpin"),
    "ardupilot": (14550, 10, "udpin"),
    "ardupilot-tcp": (5760, 10, "tcp"),
}
#: PX4 SITL's own UDP port is the companion port + 40 (14580 + i).
PX4_AUTOPILOT_PORT_OFFSET = 40
#: so at most 40 vehicles per host: vehicle 40's companion port is vehicle 0's autopilot port
PX4_MAX_VEHICLES = PX4_AUTOPILOT_PORT_OFFSET
_KINDS = ("udpin", "udpout", "tcp", "tcpin")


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
    if name == "px4" and n > PX4_MAX_VEHICLES:
        raise ValueError(
            f"the px4 port layout holds at most {PX4_MAX_VEHICLES} vehicles per host "
            f"(companion 14540+i meets autopilot 14580+j), got {n}: use --profile ardupilot "
            "or explicit connection strings (--connect udpin://HOST:PORT,...)"
        )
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


def _layout_name(profile: str, transport: str) -> str:
    """The port layout of a profile and transport (px4 has UDP only)."""
    return "px4" if profile == "px4" else ("ardupilot" if transport == "udp" else "ardupilot-tcp")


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
    layout = _layout_name(profile, transport)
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


# ---------------------------------------------------------------------------- free ports


def _ports_free(ports: list[int], kind: str, host: str = "127.0.0.1") -> bool:
    socks = []
    try:
        for p in ports:
            s = socket.socket(
                socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
            )
            socks.append(s)
            s.bind((host, p))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def free_base_port(
    profile: str, n: int, *, transport: str = "udp", rng: random.Random | None = None
) -> int:
    """A companion base port whose whole layout is free on 127.0.0.1 (probed, then released)."""
    layout = _layout_name(profile, transport)
    r = rng or random.Random()
    for _ in range(200):
        base = r.randrange(20000, 60000 - 10 * n - PX4_AUTOPILOT_PORT_OFFSET)
        ports = [s.port for s in layout_links(layout, n, base_port=base)]
        if layout == "px4":
            ports += [p + PX4_AUTOPILOT_PORT_OFFSET for p in ports]
        if _ports_free(ports, "tcp" if layout == "ardupilot-tcp" else "udp"):
            return base
    raise ValueError("no free block of loopback ports found for the demo")
