"""MAVLink framing without pymavlink's per-message objects: split datagrams, check CRCs, encode setpoints.

pymavlink decodes every packet into a message object, about 30 us each; the supervisor reads
only a few fields of a few message types. This module cuts a datagram into whole frames
(:class:`Packet`: the raw bytes as on the wire, ids, and a pymavlink message only when one is
asked for), checks each frame's CRC at C speed, and packs the supervisor's setpoints straight
into MAVLink 2 frames. pymavlink stays the reference: message definitions (formats, CRC extras)
come from its ``common`` dialect, and it decodes every frame when signing is on (it checks the
signatures and their timestamps) and every frame of a type in ``decode``.

Frame layout (MAVLink 2; MAVLink 1 has a 6-byte header without flags and a 1-byte id)::

    0xFD len incompat compat seq sysid compid msgid(3, LE) payload(len) crc(2, LE) [signature(13)]

The CRC is CRC-16/MCRF4XX over everything after the magic byte plus the message's CRC extra.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import binascii
import hashlib
import struct
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
HEADER_V1, HEADER_V2 = 6, 10
SIGNED_FLAG = 0x01
SIGNATURE_LEN = 13
_CRC_LEN = 2

_REFLECTED = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
_MAGICS = frozenset((MAGIC_V1, MAGIC_V2))
_CRC = struct.Struct("<H")
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_SIGNATURE_STAMP = struct.Struct("<BQ")


def x25_crc(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC, initial 0xFFFF) of ``data``.

    ``binascii.crc_hqx`` is the same polynomial bit-reflected: reflect every input byte, run
    it, reflect the 16-bit result.
    """
    crc = binascii.crc_hqx(data.translate(_REFLECTED), 0xFFFF)
    return (_REFLECTED[crc & 0xFF] << 8) | _REFLECTED[crc >> 8]


class Packet(NamedTuple):
    """One whole MAVLink frame as received.

    ``raw`` is the frame as on the wire (what a tlog stores); ``payload`` its payload bytes
    (MAVLink 2 strips trailing zeros: use :func:`unpack`); ``message`` the pymavlink message
    when the frame was decoded by pymavlink, else None.
    """

    raw: bytes
    msgid: int
    system: int
    component: int
    payload: bytes
    message: object | None = None


def unpack(packet: Packet, layout: struct.Struct) -> tuple:
    """The payload's fields in wire order, the stripped trailing zeros put back."""
    payload = packet.payload
    if len(payload) < layout.size:
        payload = payload + bytes(layout.size - len(payload))
    return layout.unpack_from(payload)


def split_datagram(datagram: bytes, mav, decode: frozenset[int]) -> tuple[list[Packet], int]:
    """The valid frames of one UDP datagram and the number of unreadable pieces.

    A MAVLink frame never spans datagrams, so each datagram is parsed on its own: bytes
    before a magic byte, a truncated frame, unknown incompatibility flags and a wrong CRC each
    count as one unreadable piece, and parsing goes on after them (after the whole frame for a
    wrong CRC, as pymavlink does). Frames of ids unknown to the dialect are kept unchecked, as
    pymavlink keeps them (``UNKNOWN_<id>``). With signing set up on ``mav``, or for an id in
    ``decode``, the frame is decoded by ``mav`` (pymavlink: CRC, signature, fields) and kept
    with its message when that succeeds.
    """
    packets: list[Packet] = []
    bad = 0
    signing = mav.signing.secret_key is not None
    end = len(datagram)
    i = 0
    while i < end:
        magic = datagram[i]
        if magic not in _MAGICS:
            bad += 1
            while i < end and datagram[i] not in _MAGICS:
                i += 1
            continue
        if i + 3 > end:
            bad += 1
            break
        length = datagram[i + 1]
        if magic == MAGIC_V2:
            flags = datagram[i + 2]
            header = HEADER_V2
            size = header + length + _CRC_LEN + (SIGNATURE_LEN if flags & SIGNED_FLAG else 0)
        else:
            flags = 0
            header = HEADER_V1
            size = header + length + _CRC_LEN
        if i + size > end:
            bad += 1
            break
        raw = datagram[i:i + size]
        i += size
        if flags & ~SIGNED_FLAG:
            bad += 1
            continue
        if magic == MAGIC_V2:
            system, component, msgid = raw[5], raw[6], raw[7] | raw[8] << 8 | raw[9] << 16
        else:
            system, component, msgid = raw[3], raw[4], raw[5]
        crc_end = header + length
        message = None
        if signing or msgid in decode:
            try:
                message = mav.decode(bytearray(raw))
            except mavlink.MAVError:
                bad += 1
                continue
        else:
            kind = mavlink.mavlink_map.get(msgid)
            if kind is not None and x25_crc(raw[1:crc_end] + bytes((kind.crc_extra,))) != _CRC.unpack_from(raw, crc_end)[0]:
                bad += 1
                continue
        packets.append(Packet(raw, msgid, system, component, raw[header:crc_end], message))
    return packets, bad


def packet_of(message) -> Packet:
    """A pymavlink message (already decoded and checked) as a :class:`Packet`."""
    raw = bytes(message.get_msgbuf())
    header = HEADER_V2 if raw[0] == MAGIC_V2 else HEADER_V1
    return Packet(raw, message.get_msgId(), message.get_srcSystem(), message.get_srcComponent(),
                  raw[header:header + raw[1]], message)


class FrameEncoder:
    """Packs MAVLink 2 frames of one message type for one pymavlink connection's ``mav``.

    Uses (and advances) the connection's sequence number and, when it signs, its signing
    state, exactly as ``mav.send`` would; the frame is byte-identical to pymavlink's.
    """

    def __init__(self, message_class):
        self.layout: struct.Struct = message_class.unpacker
        self.msgid: int = message_class.id
        self._crc_extra = bytes((message_class.crc_extra,))

    def encode(self, mav, *fields) -> bytes:
        """One frame of ``fields`` (wire order, as ``message_class.unpacker`` packs them)."""
        payload = self.layout.pack(*fields).rstrip(b"\x00") or b"\x00"
        signing = mav.signing
        flags = SIGNED_FLAG if signing.sign_outgoing else 0
        frame = _HEADER_V2.pack(MAGIC_V2, len(payload), flags, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                self.msgid & 0xFFFF, self.msgid >> 16) + payload
        frame += _CRC.pack(x25_crc(frame[1:] + self._crc_extra))
        if flags:
            frame += _SIGNATURE_STAMP.pack(signing.link_id, signing.timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp += 1
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return frame
