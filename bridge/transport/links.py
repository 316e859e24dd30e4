"""MAVLink links: a connection string, messages in and out, and an optional .tlog of both.

``pymavlink.mavutil.mavlink_connection`` opens the transport for any connection string
(``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, a serial device); this module frames and parses
itself with the MAVLink 2 ``common`` dialect, for three reasons:

* One mavutil connection has one source system, but a shared link carries several UAVs, each
  with its own identity: :meth:`MavLink.send` packs with one encoder per identity (own source
  ids and sequence numbers) onto the same socket.
* mavutil swallows send errors silently; here they are counted (and logged once per kind) and
  never raised, and sending never blocks: sockets are non-blocking, a full buffer drops the frame.
  ``udpout`` sockets are connected to the peer, so an absent peer's ICMP port-unreachable
  comes back as ECONNREFUSED on a later send (counted) and only the peer's datagrams are read.
* Garbage must be counted, not raised: the parser runs in robust mode, rejected input is
  counted by kind (:attr:`LinkStats.bad_data`), and on datagram links a frame that does not end
  within its datagram is counted as ``"truncated"`` and dropped (MAVLink frames never span UDP
  datagrams), so it cannot swallow the next datagram.

Signing (MAVLink 2, optional, :class:`LinkSigning`): every frame sent is signed with the
link's 32-byte secret key; received frames that are unsigned or whose signature does not check
out (wrong key, replayed timestamp) are dropped and counted as ``unsigned`` and
``bad_signature`` in :attr:`LinkStats.bad_data`.

The .tlog is the standard format read by ``mavutil.mavlink_connection(path)`` and
``mavlogdump.py``: each frame prefixed by its big-endian uint64 wall-clock time in microseconds
since the epoch (low two bits, a link id in MAVProxy's logs, are zero). It holds every frame
sent and every received frame that passed its CRC check.
"""

from __future__ import annotations

import enum
import errno
import logging
import os
import select
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType, TracebackType
from typing import BinaryIO, Final

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.identity import MavIdentity
from bridge.errors import LinkError, MessageEncodeError

__all__ = ["LinkSigning", "LinkStats", "MavLink", "split_urls", "wait_readable"]

logger = logging.getLogger(__name__)

_STREAM_READ_SIZE: Final = 4096
_IDLE_SLEEP_S: Final = 0.01
_UDP_RECEIVE_BUFFER: Final = 4 << 20
"""Receive buffer asked of a UDP socket (bytes; the kernel caps it at net.core.rmem_max): a
fleet's telemetry (100 vehicles of ``mjdmpc sitl``: about 13,000 frames, 0.7 MB a second)
waits there through a long control step instead of being dropped."""
_TLOG_LINK_ID_BITS: Final = 0x3
_LOG_SUFFIXES: Final = (".tlog", ".bin", ".log", ".px4log", ".mavlink", ".raw", ".csv")

_BAD_DATA_KINDS: Final = (
    ("Bad prefix", "bad_prefix"),
    ("invalid MAVLink prefix", "bad_prefix"),
    ("invalid MAVLink CRC", "bad_crc"),
    ("invalid MAVLink message length", "bad_length"),
    ("invalid incompat_flags", "bad_flags"),
    ("Invalid signature", "bad_signature"),
    ("Unable to unpack", "bad_payload"),
    ("Bad message", "bad_payload"),
    ("Unable to instantiate", "bad_payload"),
)
_PARSER_ERRORS: Final = (mavlink2.MAVError, struct.error, ValueError, TypeError, IndexError)


def _bad_data_kind(reason: str) -> str:
    for prefix, kind in _BAD_DATA_KINDS:
        if reason.startswith(prefix):
            return kind
    return "other"


_SIGNING_EPOCH_S: Final = 1420070400  # 2015-01-01, the origin of MAVLink signing timestamps
_SIGNING_TICKS_PER_S: Final = 100_000  # signing timestamps count 10 microseconds
_MAVLINK2_MAGIC: Final = 0xFD
_IFLAG_SIGNED: Final = 0x01


def split_urls(text: str) -> tuple[str, ...]:
    """The connection strings of a comma-separated list ``URL[,URL...]``.

    A part that is only digits is the baud rate of the serial URL before it
    (``/dev/ttyACM0,921600``), as mavutil writes them.

    Raises:
        ValueError: No URL, or an empty one.
    """
    urls: list[str] = []
    for part in text.split(","):
        part = part.strip()
        if part.isdigit() and urls:
            urls[-1] = f"{urls[-1]},{part}"
        elif part:
            urls.append(part)
        else:
            raise ValueError(f"empty connection string in {text!r}")
    return tuple(urls)


@dataclass(frozen=True)
class LinkSigning:
    """MAVLink 2 signing of a link: the shared secret key and this end's link id."""

    secret_key: bytes
    """The 32-byte secret key both ends share."""

    link_id: int = 0
    """This end's signing link id, 0..255 (tells apart links of the same system)."""

    allow_unsigned: bool = False
    """Accept unsigned frames too (they are still counted as ``unsigned``); for migrating a
    fleet, not for flying."""

    def __post_init__(self) -> None:
        if not isinstance(self.secret_key, bytes) or len(self.secret_key) != 32:
            size = len(self.secret_key) if isinstance(self.secret_key, bytes) else None
            raise ValueError(f"secret_key must be 32 bytes, got {size!r} bytes")
        link_id = self.link_id
        if isinstance(link_id, bool) or not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be an int in 0..255, got {link_id!r}")

    @classmethod
    def from_key_file(cls, path: str | os.PathLike[str], **kwargs: object) -> LinkSigning:
        """The signing of a key file: 64 hex digits (whitespace around them ignored) or 32 bytes.

        Raises:
            ValueError: The file cannot be read or holds neither form (the message names it).
        """
        try:
            data = open(path, "rb").read()
        except OSError as exc:
            raise ValueError(f"signing key file {str(path)!r}: {exc.strerror}") from exc
        text = data.strip()
        if len(text) == 64:
            try:
                return cls(bytes.fromhex(text.decode("ascii")), **kwargs)
            except (UnicodeDecodeError, ValueError):
                pass
        if len(data) == 32:
            return cls(data, **kwargs)
        raise ValueError(
            f"signing key file {str(path)!r} must hold 64 hex digits or 32 raw bytes, "
            f"got {len(data)} bytes"
        )

    def apply(self, mav: mavlink2.MAVLink, *, sign_outgoing: bool) -> None:
        """Set up a pymavlink encoder or parser with this key."""
        mav.signing.secret_key = self.secret_key
        mav.signing.link_id = self.link_id
        mav.signing.sign_outgoing = sign_outgoing
        mav.signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * _SIGNING_TICKS_PER_S)
        mav.signing.allow_unsigned_callback = _accept_unsigned if self.allow_unsigned else None


def _accept_unsigned(_mav: mavlink2.MAVLink, _message_id: int) -> bool:
    return True


def _signature_kind(data: bytes) -> str:
    """unsigned or bad_signature, from the incompat flags of the frame pymavlink refused."""
    signed = len(data) > 2 and data[0] == _MAVLINK2_MAGIC and data[2] & _IFLAG_SIGNED
    return "bad_signature" if signed else "unsigned"


def wait_readable(links: Sequence[MavLink], timeout: float) -> None:
    """Wait until one of ``links`` may have input, at most ``timeout`` s."""
    fds = [fd for link in links if (fd := link.fileno()) is not None]
    if not fds:
        time.sleep(min(max(timeout, 0.0), _IDLE_SLEEP_S))
        return
    try:
        select.select(fds, [], [], max(timeout, 0.0))
    except (OSError, ValueError):
        time.sleep(min(max(timeout, 0.0), _IDLE_SLEEP_S))


class _Transport(enum.Enum):
    UDP = enum.auto()
    TCP = enum.auto()
    OTHER = enum.auto()


@dataclass(frozen=True)
class LinkStats:
    """Counters of a :class:`MavLink` since it was opened (a snapshot)."""

    sent: Mapping[int, int]
    """Frames handed to the transport, per source system id."""

    send_errors: int
    """Frames the transport refused (ECONNREFUSED, a full buffer, a partial TCP write...)."""

    unsent_no_peer: int
    """Frames not sent because a ``udpin`` link has not heard from any peer yet."""

    received: Mapping[int, int]
    """Valid (CRC-checked) messages received, per source system id."""

    bad_data: Mapping[str, int]
    """Rejected input by kind: bad_prefix, bad_crc, bad_length, bad_flags, unsigned and
    bad_signature (with signing on), bad_payload, unknown_message (an id outside the common
    dialect), truncated, parser_error, other."""

    recv_errors: int
    """Transport errors while reading."""

    reads: int
    """Reads that returned bytes (datagrams on UDP)."""

    tlog_records: int
    """Frames written to the .tlog."""

    @property
    def total_sent(self) -> int:
        """All frames handed to the transport."""
        return sum(self.sent.values())

    @property
    def total_received(self) -> int:
        """All valid messages received."""
        return sum(self.received.values())

    @property
    def total_bad(self) -> int:
        """All rejected pieces of input."""
        return sum(self.bad_data.values())


class MavLink:
    """A MAVLink connection for one or more sender identities; a context manager.

    Thread-safe: one thread may stream while another receives. Sending never raises on a
    transport fault and never blocks (except on a serial port, whose driver may block the
    sending thread while the UART drains).

    Args:
        url: mavutil connection string, e.g. ``"udpout:127.0.0.1:14540"``,
            ``"udpin:0.0.0.0:14550"`` (port 0 picks a free one, see :attr:`local_address`),
            ``"tcp:127.0.0.1:5760"`` (one connection attempt) or ``"/dev/ttyACM0,921600"``.
            Log files are refused.
        identity: The default sender (source system and component of frames sent).
        tlog_path: Where to record every frame sent and received; None records nothing.
        signing: Sign what is sent and drop unsigned or badly signed input; None: no signing.
    """

    def __init__(
        self,
        url: str,
        identity: MavIdentity,
        *,
        tlog_path: str | os.PathLike[str] | None = None,
        signing: LinkSigning | None = None,
    ) -> None:
        if not isinstance(url, str) or not url:
            raise ValueError(f"url must be a non-empty connection string, got {url!r}")
        if not isinstance(identity, MavIdentity):
            raise ValueError(f"identity must be a MavIdentity, got {identity!r}")
        self._url = url
        self._identity = identity
        self._tlog_path = tlog_path
        if signing is not None and not isinstance(signing, LinkSigning):
            raise ValueError(f"signing must be a LinkSigning or None, got {signing!r}")
        self._signing = signing
        self._conn: mavutil.mavfile | None = None
        self._transport = _Transport.OTHER
        self._datagram = False
        self._tcp_eof = False
        self._tlog: BinaryIO | None = None
        self._tx_lock = threading.Lock()
        self._rx_lock = threading.Lock()
        self._tlog_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._encoders: dict[MavIdentity, mavlink2.MAVLink] = {}
        self._parser = self._new_parser()
        self._warned: set[str] = set()
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._sent: Counter[int] = Counter()
        self._received: Counter[int] = Counter()
        self._bad_data: Counter[str] = Counter()
        self._send_errors = 0
        self._unsent_no_peer = 0
        self._recv_errors = 0
        self._reads = 0
        self._tlog_records = 0

    def _new_parser(self) -> mavlink2.MAVLink:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        if self._signing is not None:
            self._signing.apply(parser, sign_outgoing=False)
        return parser

    @property
    def signing(self) -> LinkSigning | None:
        """The link's signing, None when it does not sign."""
        return self._signing

    def fileno(self) -> int | None:
        """The file descriptor to wait on for input; None when closed or not selectable."""
        conn = self._conn
        return None if conn is None else conn.fd

    @property
    def url(self) -> str:
        """The connection string."""
        return self._url

    @property
    def identity(self) -> MavIdentity:
        """The default sender identity."""
        return self._identity

    @property
    def is_open(self) -> bool:
        """Whether the link is open."""
        return self._conn is not None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) the socket is bound to; None for non-socket links or when closed."""
        port = getattr(self._conn, "port", None)
        if not isinstance(port, socket.socket):
            return None
        host, number = port.getsockname()[:2]
        return (host, number)

    def open(self) -> MavLink:
        """Open the transport (and the .tlog).

        Returns:
            This link.

        Raises:
            LinkError: Already open, the url names a file, or the transport or .tlog cannot be
                opened.
        """
        if self._conn is not None:
            raise LinkError(f"link url={self._url!r} is already open")
        if self._url.lower().endswith(_LOG_SUFFIXES) or os.path.isfile(self._url):
            raise LinkError(f"url={self._url!r} names a file, not a live link")
        try:
            conn = mavutil.mavlink_connection(
                self._url,
                source_system=self._identity.system_id,
                source_component=self._identity.component_id,
                retries=0,
            )
        except (OSError, ValueError, ImportError) as exc:
            raise LinkError(f"cannot open url={self._url!r}: {exc}") from exc
        try:
            self._setup_transport(conn)
            if self._tlog_path is not None:
                self._tlog = open(self._tlog_path, "wb")
        except OSError as exc:
            conn.close()
            raise LinkError(f"cannot set up url={self._url!r}: {exc}") from exc
        self._reset_counters()
        self._parser = self._new_parser()
        self._tcp_eof = False
        self._conn = conn
        logger.info("opened MAVLink link %s as %s", self._url, self._identity)
        return self

    def _setup_transport(self, conn: mavutil.mavfile) -> None:
        self._datagram = isinstance(conn, mavutil.mavudp | mavutil.mavmcast)
        if isinstance(conn, mavutil.mavudp) and not conn.broadcast:
            self._transport = _Transport.UDP
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RECEIVE_BUFFER)
            if not conn.udp_server:
                conn.port.connect(conn.destination_addr)
        elif isinstance(conn, mavutil.mavtcp):
            self._transport = _Transport.TCP
        else:
            self._transport = _Transport.OTHER

    def close(self) -> None:
        """Close the transport and the .tlog; closing a closed link does nothing."""
        with self._tx_lock, self._rx_lock:
            conn, self._conn = self._conn, None
            if conn is not None:
                conn.close()
        with self._tlog_lock:
            tlog, self._tlog = self._tlog, None
            if tlog is not None:
                tlog.close()
        if conn is not None:
            logger.info("closed MAVLink link %s: %s", self._url, self.stats())

    def __enter__(self) -> MavLink:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"MavLink({self._url!r}, {self._identity}, {state})"

    def _require_open(self) -> mavutil.mavfile:
        conn = self._conn
        if conn is None:
            raise LinkError(f"link url={self._url!r} is not open")
        return conn

    def _warn_once(self, key: str, message: str, *args: object) -> None:
        if key in self._warned:
            logger.debug(message, *args)
        else:
            self._warned.add(key)
            logger.warning(message + " (further occurrences logged at DEBUG)", *args)

    def send(self, msg: mavlink2.MAVLink_message, identity: MavIdentity | None = None) -> bool:
        """Pack a message as ``identity`` (default: the link's) and hand it to the transport.

        Args:
            msg: A pymavlink message object (its header is overwritten when packed).
            identity: The sender to stamp; each identity keeps its own sequence numbers.

        Returns:
            Whether the transport took the frame; failures are counted in :meth:`stats`.

        Raises:
            LinkError: The link is closed.
            MessageEncodeError: A field value does not fit its wire type.
        """
        sender = self._identity if identity is None else identity
        with self._tx_lock:
            conn = self._require_open()
            encoder = self._encoders.get(sender)
            if encoder is None:
                encoder = mavlink2.MAVLink(None, sender.system_id, sender.component_id)
                if self._signing is not None:
                    self._signing.apply(encoder, sign_outgoing=True)
                self._encoders[sender] = encoder
            try:
                frame = bytes(msg.pack(encoder))
            except (struct.error, OverflowError, TypeError, ValueError) as exc:
                raise MessageEncodeError(f"cannot encode {msg.get_type()}: {exc}") from exc
            encoder.seq = (encoder.seq + 1) % 256
            sent = self._write(conn, frame)
        if sent:
            with self._stats_lock:
                self._sent[sender.system_id] += 1
            self._record(frame)
        return sent

    def _write(self, conn: mavutil.mavfile, frame: bytes) -> bool:
        try:
            if self._transport is _Transport.UDP:
                if conn.udp_server:
                    peers = tuple(conn.clients)
                    if not peers:
                        with self._stats_lock:
                            self._unsent_no_peer += 1
                        return False
                    for peer in peers:
                        conn.port.sendto(frame, peer)
                else:
                    conn.port.send(frame)
            elif self._transport is _Transport.TCP:
                written = conn.port.send(frame)
                if written != len(frame):
                    raise OSError(errno.EIO, f"partial TCP write ({written}/{len(frame)} bytes)")
            elif conn.write(frame) == -1:
                raise OSError(errno.EIO, "transport reported a dead port")
        except OSError as exc:
            with self._stats_lock:
                self._send_errors += 1
            key = f"send:{exc.errno}"
            self._warn_once(key, "send on %s failed: %s", self._url, exc)
            return False
        return True

    def receive(
        self, timeout: float = 0.0, max_messages: int = 256
    ) -> list[mavlink2.MAVLink_message]:
        """Read and parse what has arrived, waiting up to ``timeout`` for a first message.

        Never raises on bad input or transport faults: they are counted in :meth:`stats`.

        Args:
            timeout: Longest wait for the first message, s; 0 returns at once.
            max_messages: Stop once this many messages are parsed or this many reads made, so
                a flood cannot hold the caller (a read's messages are always all returned).

        Returns:
            Valid messages, oldest first.

        Raises:
            LinkError: The link is closed.
        """
        deadline = time.monotonic() + timeout
        messages: list[mavlink2.MAVLink_message] = []
        with self._rx_lock:
            conn = self._require_open()
            reads = 0
            while len(messages) < max_messages and reads < max_messages:
                data = self._read(conn)
                if data:
                    reads += 1
                    with self._stats_lock:
                        self._reads += 1
                    self._parse(data, messages)
                    continue
                remaining = deadline - time.monotonic()
                if messages or remaining <= 0:
                    break
                self._wait_readable(conn, remaining)
        return messages

    def _read(self, conn: mavutil.mavfile) -> bytes:
        try:
            if self._transport is _Transport.UDP:
                data = conn.recv()  # mavutil maps EAGAIN and ECONNREFUSED to no data
            elif self._transport is _Transport.TCP:
                if self._tcp_eof:
                    return b""
                try:
                    data = conn.port.recv(_STREAM_READ_SIZE)
                except BlockingIOError:
                    return b""
                if not data:
                    self._tcp_eof = True
                    logger.warning("TCP peer of %s closed the connection", self._url)
            else:
                data = conn.recv(_STREAM_READ_SIZE)
        except OSError as exc:
            with self._stats_lock:
                self._recv_errors += 1
            self._warn_once(f"recv:{exc.errno}", "receive on %s failed: %s", self._url, exc)
            return b""
        return bytes(data) if data else b""

    def _wait_readable(self, conn: mavutil.mavfile, timeout: float) -> None:
        if conn.fd is None or (self._transport is _Transport.TCP and self._tcp_eof):
            time.sleep(min(timeout, _IDLE_SLEEP_S))
            return
        try:
            select.select([conn.fd], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(min(timeout, _IDLE_SLEEP_S))

    def _parse(self, data: bytes, messages: list[mavlink2.MAVLink_message]) -> None:
        accepted: list[mavlink2.MAVLink_message] = []
        bad: Counter[str] = Counter()
        try:
            msg = self._parser.parse_char(data)
            while msg is not None:
                if msg.get_type() == "BAD_DATA":
                    kind = _bad_data_kind(msg.reason)
                    if kind == "bad_signature":
                        kind = _signature_kind(bytes(msg.data))
                    bad[kind] += 1
                elif isinstance(msg, mavlink2.MAVLink_unknown):
                    bad["unknown_message"] += 1
                else:
                    accepted.append(msg)
                msg = self._parser.parse_char(b"")
        except _PARSER_ERRORS as exc:
            bad["parser_error"] += 1
            logger.debug("parser error on %s: %s", self._url, exc)
            self._parser = self._new_parser()
        if self._datagram and self._parser.buf_len() > 0:
            bad["truncated"] += 1
            self._parser = self._new_parser()
        with self._stats_lock:
            self._bad_data.update(bad)
            self._received.update(msg.get_srcSystem() for msg in accepted)
        for msg in accepted:
            self._record(bytes(msg.get_msgbuf()))
        messages.extend(accepted)

    def _record(self, frame: bytes) -> None:
        if self._tlog is None:
            return
        usec = int(time.time() * 1e6) & ~_TLOG_LINK_ID_BITS
        with self._tlog_lock:
            if self._tlog is None:
                return
            try:
                self._tlog.write(struct.pack(">Q", usec) + frame)
                self._tlog.flush()
            except OSError as exc:
                self._warn_once("tlog", "writing the tlog of %s failed: %s", self._url, exc)
                return
        with self._stats_lock:
            self._tlog_records += 1

    def stats(self) -> LinkStats:
        """A snapshot of the counters since the link was opened."""
        with self._stats_lock:
            return LinkStats(
                sent=MappingProxyType(dict(self._sent)),
                send_errors=self._send_errors,
                unsent_no_peer=self._unsent_no_peer,
                received=MappingProxyType(dict(self._received)),
                bad_data=MappingProxyType(dict(self._bad_data)),
                recv_errors=self._recv_errors,
                reads=self._reads,
                tlog_records=self._tlog_records,
            )
