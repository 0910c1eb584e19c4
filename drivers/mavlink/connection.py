"""A MAVLink byte link opened from a mavutil connection string (UDP, TCP, serial).

The transports are pymavlink's own ``mavutil`` port classes; the few behaviours a daemon
cannot live with are overridden in small subclasses: a TCP client connects once with a
timeout instead of retrying with ``sleep`` and ``print``, a lost TCP peer is reported as a
`MavlinkLinkError` instead of a print, a TCP server drops a departed client and waits for
the next one, and write failures raise or report instead of printing. Only the bytes travel
through here; the codec is `drivers.mavlink.dialect`.

Endpoints (mavutil's syntax)::

    udpin:HOST:PORT     listen for datagrams (PORT 0: any free port); replies go to senders
    udpout:HOST:PORT    send datagrams to HOST:PORT, receive the replies
    udp:HOST:PORT       same as udpin (mavutil's legacy spelling)
    tcp:HOST:PORT       TCP client
    tcpin:HOST:PORT     TCP server, one client at a time
    /dev/ttyUSB0        serial device (baud from the `baud` argument or "DEVICE,BAUD")
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import time
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink import mavutil

from drivers.mavlink.errors import MavlinkConfigError, MavlinkLinkError

Scheme = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

#: Largest chunk read from a stream in one call [bytes] (a UDP read takes one whole datagram).
READ_CHUNK = 65535
#: Default time a TCP client waits for the connection to be accepted [s].
DEFAULT_CONNECT_TIMEOUT = 2.0
#: Default serial baud rate [bit/s].
DEFAULT_BAUD = 115200

_SCHEMES: dict[str, Scheme] = {
    "udpin": "udpin",
    "udp": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpin": "tcpin",
}
_USAGE = (
    "use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial "
    "device path (e.g. /dev/ttyUSB0)"
)


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string.

    Attributes
    ----------
    text
        The string as given.
    scheme
        Transport and direction.
    host, port
        Socket address (network schemes); ``""`` and 0 for serial.
    device, baud
        Serial device path and baud rate [bit/s] (serial only).
    """

    text: str
    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def datagram(self) -> bool:
        """True for UDP: every read is one whole datagram."""
        return self.scheme in ("udpin", "udpout")


def parse_endpoint(text: str, baud: int = DEFAULT_BAUD) -> Endpoint:
    """Parse a mavutil-style connection string.

    Parameters
    ----------
    text
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udp:HOST:PORT``, ``tcp:HOST:PORT``,
        ``tcpin:HOST:PORT``, or a serial device path, optionally ``DEVICE,BAUD``.
    baud
        Serial baud rate [bit/s] when `text` does not carry one.

    Returns
    -------
    Endpoint

    Raises
    ------
    MavlinkConfigError
        One line naming the string and what is accepted. Log files, ``mcast:``,
        ``udpbcast:`` and websockets are refused on purpose (this is a live IMU link).
    """
    if not isinstance(text, str) or not text.strip():
        raise MavlinkConfigError(f"empty MAVLink endpoint: {_USAGE}")
    text = text.strip()
    head, sep, rest = text.partition(":")
    if sep and head.lower() in _SCHEMES:
        scheme = _SCHEMES[head.lower()]
        host, sep2, port_text = rest.rpartition(":")
        if not sep2 or not host:
            raise MavlinkConfigError(f"MAVLink endpoint {text!r} needs HOST:PORT after {head}:")
        try:
            port = int(port_text)
        except ValueError:
            raise MavlinkConfigError(
                f"MAVLink endpoint {text!r}: port {port_text!r} is not an integer"
            ) from None
        lowest = 0 if scheme in ("udpin", "tcpin") else 1
        if not lowest <= port <= 65535:
            raise MavlinkConfigError(
                f"MAVLink endpoint {text!r}: port must be in {lowest}..65535, got {port}"
            )
        return Endpoint(text=text, scheme=scheme, host=host, port=port)
    if text.startswith("/") or text.upper().startswith("COM"):
        device, comma, baud_text = text.partition(",")
        if comma:
            try:
                baud = int(baud_text)
            except ValueError:
                raise MavlinkConfigError(
                    f"MAVLink endpoint {text!r}: baud {baud_text!r} is not an integer"
                ) from None
        if baud <= 0:
            raise MavlinkConfigError(f"MAVLink endpoint {text!r}: baud must be positive")
        return Endpoint(text=text, scheme="serial", device=device, baud=baud)
    raise MavlinkConfigError(f"unsupported MAVLink endpoint {text!r}: {_USAGE}")


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def peer_matches(peer: str, address: tuple[str, int] | None) -> bool:
    """True when a datagram from `address` (host, port) passes the filter `peer`.

    `peer` is ``""`` (anyone), ``HOST`` or ``HOST:PORT``; HOST is compared as text, so give
    the numeric address the datagrams come from (e.g. ``127.0.0.1``).
    """
    if not peer:
        return True
    if address is None:
        return False
    host, sep, port = peer.rpartition(":")
    if not sep:
        return address[0] == peer
    return address[0] == host and str(address[1]) == port


class _Udp(mavutil.mavudp):  # type: ignore[misc]
    """mavutil's UDP socket that remembers each datagram's source and learns only allowed peers.

    A ``udpin:`` end sends its replies (our heartbeats) to every peer it has heard from; a
    datagram from a peer that fails the filter is still returned (the receiver counts and drops
    it) but does not make that peer a client.
    """

    def __init__(self, address: str, input: bool, peer: str) -> None:
        self.allowed_peer = peer
        self.last_source: tuple[str, int] | None = None
        super().__init__(address, input=input)

    def recv(self, n: int | None = None) -> bytes:
        try:
            data, addr = self.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b""
            raise
        source = self.last_source = (addr[0], addr[1])  # (host, port) of IPv4 and IPv6
        if self.udp_server and (not self.allowed_peer or peer_matches(self.allowed_peer, source)):
            self.clients.add(addr)
            self.clients_last_alive[addr] = time.time()
        datagram: bytes = data
        return datagram


class _TcpClient(mavutil.mavtcp):  # type: ignore[misc]
    """mavutil's TCP client: one connection attempt with a timeout, errors instead of prints."""

    def __init__(self, address: str, connect_timeout: float) -> None:
        self._connect_timeout = connect_timeout
        super().__init__(address, autoreconnect=False, retries=0)

    def do_connect(self) -> None:
        self.port = socket.create_connection(self.destination_addr, self._connect_timeout)
        self.port.setblocking(False)
        self.port.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        os.set_inheritable(self.port.fileno(), False)

    def recv(self, n: int | None = None) -> bytes:
        try:
            data: bytes = self.port.recv(n or READ_CHUNK)
        except BlockingIOError:
            return b""
        if not data:
            raise ConnectionResetError(errno.ECONNRESET, "connection closed by peer")
        return data

    def write(self, buf: bytes) -> bool:
        # A partial send (full buffer) tears one frame; the peer's parser skips it as BAD_DATA.
        try:
            return int(self.port.send(buf)) == len(buf)
        except BlockingIOError:
            return False


class _TcpServer(mavutil.mavtcpin):  # type: ignore[misc]
    """mavutil's TCP server (its listening socket): one client at a time, survives its leaving."""

    client: socket.socket | None

    def __init__(self, address: str) -> None:
        super().__init__(address)
        self.client = None
        self.disconnects = 0

    def _accept(self) -> socket.socket | None:
        """The connected client, accepting a waiting one first; None when there is none."""
        if self.client is not None:
            return self.client
        listening: socket.socket = self.listen
        try:
            client, _ = listening.accept()
        except BlockingIOError:
            return None
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        os.set_inheritable(client.fileno(), False)
        self.client = client
        self.fd = client.fileno()
        return client

    def _drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client = None
        self.fd = self.listen.fileno()
        self.disconnects += 1

    def recv(self, n: int | None = None) -> bytes:
        client = self._accept()
        if client is None:
            return b""
        try:
            data = client.recv(n or READ_CHUNK)
        except BlockingIOError:
            return b""
        except (ConnectionResetError, BrokenPipeError):
            data = b""
        if not data:
            self._drop_client()
        return data

    def write(self, buf: bytes) -> bool:
        client = self._accept()
        if client is None:
            return False
        try:
            return client.send(buf) == len(buf)
        except BlockingIOError:
            return False
        except OSError:
            self._drop_client()
            return False

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        self.listen.close()


class _Serial(mavutil.mavserial):  # type: ignore[misc]
    """mavutil's serial port (needs pyserial); a failed write raises instead of printing."""

    def write(self, buf: bytes) -> bool:
        return int(self.port.write(bytes(buf))) == len(buf)


@dataclass
class WriteStats:
    """What has been written to a link.

    Attributes
    ----------
    sent
        Messages handed to the OS.
    dropped
        Messages not sent: no peer known yet (``udpin:`` before a peer spoke, ``tcpin:``
        before a client connected), or a full socket buffer.
    bytes_sent
        Bytes of the messages sent.
    """

    sent: int = 0
    dropped: int = 0
    bytes_sent: int = 0


class CodecFile:
    """The ``file`` a pymavlink codec writes its frames to: a `Connection`, outcomes counted."""

    def __init__(self, connection: Connection) -> None:
        self.connection = connection
        self.stats = WriteStats()

    def write(self, buf: Any) -> None:
        """Write one encoded frame (called by the codec's ``*_send`` methods)."""
        data = bytes(buf)
        if self.connection.write(data):
            self.stats.sent += 1
            self.stats.bytes_sent += len(data)
        else:
            self.stats.dropped += 1


class Connection:
    """An open MAVLink byte link: non-blocking reads and writes over one endpoint.

    Parameters
    ----------
    endpoint
        Connection string (see the module docstring) or a parsed `Endpoint`.
    baud
        Serial baud rate [bit/s] when the string carries none.
    connect_timeout
        How long a TCP client waits for the connection [s].
    peer
        UDP only: ``""``, ``HOST`` or ``HOST:PORT`` of the one peer whose datagrams count
        (`source_allowed` tells after each `read`).

    Raises
    ------
    MavlinkConfigError
        The string is not understood.
    MavlinkLinkError
        The endpoint cannot be opened now (TCP refused, serial device missing, address in
        use); one line, fit for a log; opening again later may succeed.
    """

    def __init__(
        self,
        endpoint: str | Endpoint,
        baud: int = DEFAULT_BAUD,
        connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
        peer: str = "",
    ) -> None:
        self.peer = peer
        #: False when the last datagram read came from a peer that fails the `peer` filter.
        self.source_allowed = True
        self.endpoint = (
            endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint, baud)
        )
        self._closed = False
        ep = self.endpoint
        address = f"{ep.host}:{ep.port}"
        try:
            if ep.scheme in ("udpin", "udpout"):
                self._port: Any = _Udp(address, input=ep.scheme == "udpin", peer=peer)
            elif ep.scheme == "tcp":
                self._port = _TcpClient(address, connect_timeout)
            elif ep.scheme == "tcpin":
                self._port = _TcpServer(address)
            else:
                self._port = _Serial(ep.device, baud=ep.baud)
        except ImportError:
            raise MavlinkLinkError(
                f"cannot open MAVLink endpoint {ep.text!r}: serial links need the pyserial "
                "package (pip install pyserial)"
            ) from None
        except (OSError, ValueError) as exc:
            raise MavlinkLinkError(
                f"cannot open MAVLink endpoint {ep.text!r}: {_one_line(exc)}"
            ) from None
        # UDP: ask the kernel whether a datagram waits before reading (a read that finds
        # nothing raises EAGAIN inside the socket module, four times the cost of a poll)
        self._udp: _Udp | None = self._port if isinstance(self._port, _Udp) else None
        self._readable: Any = None
        if self._udp is not None:
            self._readable = select.poll()
            self._readable.register(self._udp.port.fileno(), select.POLLIN)

    # ---- properties ------------------------------------------------------------------------
    @property
    def datagram(self) -> bool:
        """True when every `read` returns one whole UDP datagram."""
        return self._udp is not None

    @property
    def closed(self) -> bool:
        """True once `close` was called."""
        return self._closed

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) this end's socket is bound to (handy with port 0); None for serial."""
        sock = getattr(self._port, "listen", None) or getattr(self._port, "port", None)
        if not isinstance(sock, socket.socket):
            return None
        host, port = sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def peer_disconnects(self) -> int:
        """How many TCP clients left a ``tcpin`` server (0 for other schemes)."""
        return int(getattr(self._port, "disconnects", 0))

    # ---- I/O -----------------------------------------------------------------------------------
    def read(self) -> bytes:
        """Read what is there without blocking: one datagram, or a chunk of a stream.

        Returns
        -------
        bytes
            Empty when nothing is waiting.

        Raises
        ------
        MavlinkLinkError
            The link is lost (TCP peer closed it, serial device gone) or closed.
        """
        if self._closed:
            raise MavlinkLinkError(f"MAVLink endpoint {self.endpoint.text!r} is closed")
        udp = self._udp
        if udp is not None and not self._readable.poll(0):
            return b""
        try:
            data = self._port.recv(READ_CHUNK)
        except (OSError, ValueError) as exc:
            raise MavlinkLinkError(
                f"MAVLink link {self.endpoint.text!r} lost: {_one_line(exc)}"
            ) from None
        if not data:
            return b""
        if udp is not None:
            self.source_allowed = not self.peer or peer_matches(self.peer, udp.last_source)
        return bytes(data)

    def fileno(self) -> int:
        """The descriptor that turns readable when `read` has something: for ``select``.

        A ``tcpin:`` server's changes when its client connects (the client's socket) or
        leaves (the listening socket again): ask for it again after each `read`.

        Raises
        ------
        MavlinkLinkError
            When the link is closed or has no descriptor (a serial port outside Linux).
        """
        if self._closed:
            raise MavlinkLinkError(f"MAVLink endpoint {self.endpoint.text!r} is closed")
        fd = self._port.fd
        if fd is None:
            raise MavlinkLinkError(
                f"MAVLink endpoint {self.endpoint.text!r} has no file descriptor; poll it"
            )
        return int(fd)

    def wait(self, timeout: float) -> bool:
        """Block until something can be read or `timeout` [s] passes; True if readable."""
        if self._closed:
            return False
        fd = self._port.fd
        if fd is None:  # serial port without a file descriptor (not on Linux)
            time.sleep(max(0.0, min(timeout, 0.001)))
            return True
        try:
            readable, _, _ = select.select([fd], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return False
        return bool(readable)

    def write(self, data: bytes) -> bool:
        """Send bytes without blocking.

        Returns
        -------
        bool
            True when handed to the OS; False when dropped (no UDP/TCP peer known yet, or the
            socket buffer is full).

        Raises
        ------
        MavlinkLinkError
            The link is lost or closed.
        """
        if self._closed:
            raise MavlinkLinkError(f"MAVLink endpoint {self.endpoint.text!r} is closed")
        udp = self._udp
        if udp is not None:
            if udp.udp_server and not udp.clients:
                return False
            udp.write(data)  # mavutil ignores socket errors on UDP (e.g. ECONNREFUSED)
            return True
        try:
            return bool(self._port.write(data))
        except (OSError, ValueError) as exc:
            raise MavlinkLinkError(
                f"MAVLink link {self.endpoint.text!r} lost: {_one_line(exc)}"
            ) from None

    def close(self) -> None:
        """Close the link (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError, AttributeError):
            self._port.close()
