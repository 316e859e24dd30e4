"""PX4's way of serving a UDP client: listen on one port and also send to a fixed address.

A PX4 SITL instance ``i`` binds local port ``14580 + i`` and sends to the offboard API port
``14540 + i`` (and to a ground station on 14550 from 18570 + i), so a client that only listens
(``udpin://:14540``) hears the vehicle first and answers to where the datagrams came from. A
plain ``udpin`` link (:class:`bridge.MavLink`) only answers peers that wrote first; this one
starts with its fixed peers already known and adds those that write to it.
"""

from __future__ import annotations

import os
import socket
import time

from pymavlink import mavutil

from bridge import LinkError, LinkSigning, MavIdentity, MavLink

__all__ = ["PeerLink", "parse_address"]


def parse_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` as a (numeric IPv4 host, port) pair, e.g. ``"127.0.0.1:14540"``.

    Raises:
        ValueError: Not HOST:PORT with a port in 1..65535, or the host does not resolve.
    """
    host, sep, port_text = text.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not host or not 1 <= port <= 65535:
        raise ValueError(f"address must be HOST:PORT with a port in 1..65535, got {text!r}")
    try:
        return socket.gethostbyname(host), port
    except OSError as exc:
        raise ValueError(f"address host {host!r} does not resolve: {exc}") from exc


class PeerLink(MavLink):
    """A :class:`bridge.MavLink` on a ``udpin:`` url that also sends to fixed peers.

    Args:
        url: ``udpin:HOST:PORT`` to bind.
        identity: The default sender.
        peers: (host, port) pairs that get every frame from the start.
        tlog_path: Where to record the link; None records nothing.
        signing: Sign what is sent and drop unsigned or badly signed input; None: no signing.
    """

    def __init__(
        self,
        url: str,
        identity: MavIdentity,
        peers: tuple[tuple[str, int], ...],
        *,
        tlog_path: str | os.PathLike[str] | None = None,
        signing: LinkSigning | None = None,
    ) -> None:
        super().__init__(url, identity, tlog_path=tlog_path, signing=signing)
        self.peers = peers

    def open(self) -> PeerLink:
        """Open the socket and add the fixed peers.

        Raises:
            LinkError: As :meth:`bridge.MavLink.open`, or the url is not ``udpin:``.
        """
        super().open()
        # The bridge's link keeps the mavutil connection; its udpin socket sends to every
        # address in ``clients``, which mavutil fills from received datagrams.
        conn = self._conn
        if not (isinstance(conn, mavutil.mavudp) and conn.udp_server):
            self.close()
            raise LinkError(f"url={self.url!r} must be udpin:HOST:PORT to send to fixed peers")
        for peer in self.peers:
            conn.clients.add(peer)
            conn.clients_last_alive[peer] = time.time()
        return self
