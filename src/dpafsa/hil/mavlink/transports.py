"""Non-blocking socket transports of a MAVLink link: UDP, TCP client, TCP server.

A :class:`Transport` moves bytes; framing is the codec's business
(:mod:`dpafsa.hil.mavlink.codec`).  ``stream`` tells datagram from stream semantics.
"""

from __future__ import annotations

import abc
import errno
import socket

from dpafsa.hil.mavlink.ports import LinkSpec

MAX_DATAGRAM = 65535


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
