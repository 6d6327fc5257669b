"""A ``udpin`` link's peers: the pinned autopilot address and its changes, a peer set safe to send
to while another thread adds to it, and datagram-bounded parsing of what arrives."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 from the start

from collections import Counter
from dataclasses import dataclass

from pymavlink import mavutil


mavlink = mavutil.mavlink


@dataclass(frozen=True)
class PeerChange:
    """The ``udpin`` link pinned the autopilot's address: at executor time ``t_s``, from
    ``previous`` (None: the first pin) to ``address``, and why ("first heartbeat", "signed
    heartbeat", "silent for X s")."""

    t_s: float
    previous: tuple | None
    address: tuple
    why: str


class PeerSet(set):
    """The peers a ``udpin`` connection answers: a set that iterates over a copy of itself, so
    one thread may add a peer while another sends to them all (``set.copy`` runs under the GIL
    in one C call; a plain set's iterator fails when the set changes size)."""

    def __iter__(self):
        return set.__iter__(set.copy(self))


def next_datagram_message(connection, rejected: Counter):
    """pymavlink's ``mavudp.recv_msg``, with datagram boundaries kept. A UDP datagram carries
    whole frames, but pymavlink parses a byte stream: the partial frame at the end of a bad
    datagram (garbage with a frame marker in it, a wrong length, a cut frame) waited for
    bytes from the next datagram and took the good frames there with it. Frames left from
    the last datagram are parsed first; what is then left is a partial frame, dropped
    (counted in ``rejected["truncated"]``) before the next datagram is read."""
    parser = connection.mav
    connection.pre_message()
    message = parser.parse_char(b"")
    if message is None:
        if parser.buf_len() > 0:
            rejected["truncated"] += 1
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            parser.have_prefix_error = False
        data = connection.recv()
        if not data:
            return None
        if connection.first_byte:
            connection.auto_mavlink_version(data)
        message = parser.parse_char(data)
    if message is not None:
        connection.post_message(message)
    return message
