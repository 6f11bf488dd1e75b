"""The bridge's UDP link to one vehicle: bound to one interface, hearing only that vehicle.

pymavlink's ``udpout`` socket is never bound (the kernel binds it to 0.0.0.0 on the first send)
and takes a datagram from any source as the vehicle's. :class:`VehicleUdp` binds to the address
it is configured for -- by default the local address the kernel would send to the vehicle from,
so ``udpout:127.0.0.1:14560`` listens on loopback only -- and drops, counting
``foreign_source``, every datagram whose source is not the vehicle's address and port.

pymavlink's ``udpin`` socket sends to every address that ever sent it a datagram, signed or not.
:class:`VehicleUdpIn` (the vehicle sends first, to the URL's address) sends to nobody until the
link accepts a message -- with signing on, only a correctly signed one -- and then takes that
message's source as the vehicle's, dropping every other source as ``foreign_source``. A
reconnect (the vehicle silent for ``vehicle_timeout_s``) opens a fresh socket that learns again.

pymavlink's parser keeps the bytes a datagram left over for the next one, as if UDP were a byte
stream, so one stray byte in front of every frame kept a vehicle out for good. A datagram holds
whole frames: both sockets let the parser finish what the last datagram held (whole frames left
in its buffer come out in order), then drop a remaining partial frame, counted
``partial_frame``, before reading the next datagram.

:meth:`_WholeDatagrams.recv_frames` reads one datagram and returns all its frames at once (the
bridge's loop; ``recv``/``recv_msg`` stay for pymavlink's own callers). Frames of the message ids
in ``record_only_ids`` -- those the link only writes to its tlog and never reads -- are checked
(CRC with the message's CRC extra, then the signature through the parser's own
``check_signature``) and returned as bytes without being decoded into a message object; any
frame that does not pass, and every other frame, goes through pymavlink's parser as before, so
its refusals are counted exactly as before. Frames of the ids in ``fast_decode_ids`` (the pose
the bridge reads from every telemetry datagram) pass the same checks and are then unpacked with
the message's own precompiled struct into the message object pymavlink's ``decode`` would build
(the same class, fields, header, CRC, buffers and signed flag): what its per-byte parser costs
is skipped, not what it checks. Both paths count what pymavlink's parser counts for an accepted
frame (packets, bytes, signed and good signatures).
"""

from __future__ import annotations

import socket
from collections import Counter
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

_CRC_EXTRA = {msg_id: bytes([cls.crc_extra]) for msg_id, cls in mavlink.mavlink_map.items()}


V2_HEADER_LEN = 10
V2_SIGNATURE_LEN = 13


class _WholeDatagrams:
    """Mixin for a pymavlink UDP connection: a datagram's leftover partial frame never joins the next."""

    mav: Any
    dropped: Counter[str]
    _drain_mark: int | None = None
    record_only_ids: frozenset[int] = frozenset()
    """Message ids returned by :meth:`recv_frames` as checked raw frames, not decoded."""
    fast_decode_ids: frozenset[int] = frozenset()
    """Message ids :meth:`recv_frames` checks as record-only ones and decodes with their struct
    (``fast_decodable``: no array or string fields)."""

    def _read_datagram(self) -> bytes | None:
        raise NotImplementedError

    def recv_frames(self) -> list[Any] | None:
        """Every frame of the next datagram, in order: a decoded message (BAD_DATA included) or,
        for ``record_only_ids``, the checked raw frame as bytes; None when nothing is waiting."""
        data = self._read_datagram()
        if data is None:
            return None
        mav = self.mav
        out: list[Any] = []
        start, end = 0, len(data)
        record_only, fast = self.record_only_ids, self.fast_decode_ids
        checked = record_only or fast
        while start < end:
            frame_end = self._checked_end(data, start, end) if checked else -1
            if frame_end < 0:
                break
            frame = data[start:frame_end]
            msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            out.append(frame if msg_id in record_only else _decode_checked(frame, msg_id))
            mav.total_packets_received += 1
            mav.total_bytes_received += len(frame)
            if frame[2]:  # signed, and the signature passed (_checked_end)
                mav.signing.sig_count += 1
                mav.signing.goodsig_count += 1
            start = frame_end
        if start < end:
            try:
                out += mav.parse_buffer(data[start:] if start else data) or []
            except Exception as exc:  # pymavlink raises for some corrupt frames even when robust
                self.dropped[f"parse:{type(exc).__name__}"] += 1
            if mav.buf_len() > 0:
                self.dropped["partial_frame"] += 1
                self._reset_parser()
        return out

    def _checked_end(self, data: bytes, start: int, end: int) -> int:
        """End of the record-only or fast-decoded frame at ``data[start:]`` when it passes the
        checks, else -1."""
        if data[start] != mavlink.PROTOCOL_MARKER_V2 or end - start < V2_HEADER_LEN + 2:
            return -1
        length, incompat = data[start + 1], data[start + 2]
        msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
        if (
            msg_id not in self.record_only_ids and msg_id not in self.fast_decode_ids
        ) or incompat & ~mavlink.MAVLINK_IFLAG_SIGNED:
            return -1
        crc_end = start + V2_HEADER_LEN + length
        frame_end = crc_end + 2 + (V2_SIGNATURE_LEN if incompat else 0)
        if frame_end > end:
            return -1
        crc = mavlink.x25crc(data[start + 1 : crc_end])
        crc.accumulate(_CRC_EXTRA[msg_id])
        if crc.crc != data[crc_end] | data[crc_end + 1] << 8:
            return -1
        mav = self.mav
        if mav.signing.secret_key is None:
            return frame_end if not incompat else -1
        if not incompat or not mav.check_signature(
            bytearray(data[start:frame_end]), data[start + 5], data[start + 6]
        ):
            return -1
        return frame_end

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _parse_leftovers_first(self) -> bool:
        """True when ``recv`` should return nothing yet: the parser still holds bytes that the
        previous empty read turned into a message (there may be more whole frames behind them)."""
        mav = self.mav
        if mav.buf_len() <= 0:
            self._drain_mark = None
            return False
        if self._drain_mark != mav.total_packets_received:
            self._drain_mark = mav.total_packets_received
            return True
        self.dropped["partial_frame"] += 1
        self._reset_parser()
        self._drain_mark = None
        return False


def fast_decodable(msg_id: int) -> bool:
    """Whether a message is one struct of scalars (no arrays, no strings): ``_decode_checked``'s."""
    cls = mavlink.mavlink_map.get(msg_id)
    return (
        cls is not None
        and all(length == 1 for length in cls.lengths)
        and not any(kind.startswith("char") for kind in cls.fieldtypes)
    )


def _decode_checked(frame: bytes, msg_id: int) -> Any:
    """The message pymavlink's ``MAVLink.decode`` builds from ``frame``, a MAVLink 2 frame that
    passed the CRC and signature checks (``_checked_end``) of a ``fast_decodable`` message: the
    payload zero-padded to its full size (MAVLink 2 trims trailing zeros), unpacked, reordered
    into the fields' declared order, and the same private attributes set."""
    cls = mavlink.mavlink_map[msg_id]
    signature_len = V2_SIGNATURE_LEN if frame[2] & mavlink.MAVLINK_IFLAG_SIGNED else 0
    crc_at = len(frame) - 2 - signature_len
    size = cls.unpacker.size
    payload = frame[V2_HEADER_LEN:crc_at]
    if len(payload) < size:
        payload += bytes(size - len(payload))
    values = cls.unpacker.unpack(payload[:size])
    msg = cls(*[values[i] for i in cls.orders])
    msgbuf = bytearray(frame)
    msg._signed = bool(signature_len)
    if signature_len:
        msg._link_id = msgbuf[-13]
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:crc_at]
    msg._crc = frame[crc_at] | frame[crc_at + 1] << 8
    msg._header = mavlink.MAVLink_header(msg_id, frame[2], frame[3], frame[1], frame[4], frame[5], frame[6])
    return msg


def route_source_address(host: str, port: int) -> str:
    """The local IPv4 address the kernel would send from to reach ``(host, port)`` (no packet is sent)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((host, port))
        return str(probe.getsockname()[0])
    finally:
        probe.close()


class VehicleUdp(_WholeDatagrams, mavutil.mavudp):  # type: ignore[misc]
    """A pymavlink ``udpout`` connection bound to ``bind_host`` that hears only the vehicle.

    Parameters
    ----------
    device : str
        ``host:port`` of the vehicle (the part after ``udpout:``).
    bind_host : str or None
        Local address to bind (port ephemeral); None: the one that routes to the vehicle.
    dropped : Counter
        Where rejected datagrams are counted, by reason (the link's ``stats.dropped``).
    """

    def __init__(
        self,
        device: str,
        bind_host: str | None,
        dropped: Counter[str],
        source_system: int = 255,
        source_component: int = 0,
    ) -> None:
        host, sep, port_text = device.rpartition(":")
        if not sep or not port_text.isdigit():
            raise ValueError(f"url: expected udpout:HOST:PORT, got udpout:{device}")
        address = socket.gethostbyname(host)
        self.vehicle_addr = (address, int(port_text))
        self.dropped = dropped
        super().__init__(device, input=False, source_system=source_system, source_component=source_component)
        # Resolved once: pymavlink's write() resolves again only when the host name changes.
        self.destination_addr = self.vehicle_addr
        self.resolved_destination_addr = address
        local = bind_host if bind_host is not None else route_source_address(*self.vehicle_addr)
        try:
            self.port.bind((local, 0))
        except OSError:
            self.port.close()
            raise

    def recv(self, n: int | None = None) -> bytes:
        if self._parse_leftovers_first():
            return b""
        data = self._read_datagram()
        return b"" if data is None else data

    def _read_datagram(self) -> bytes | None:
        for _ in range(256):  # bounded: a flood from elsewhere must not hold the loop
            try:
                data, source = self.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return None  # nothing waiting, or the ICMP of a vehicle not up yet
            if source != self.vehicle_addr:
                self.dropped["foreign_source"] += 1
                continue
            return data
        return None


class VehicleUdpIn(_WholeDatagrams, mavutil.mavudp):  # type: ignore[misc]
    """A pymavlink ``udpin`` connection that talks only to the source it was told to accept.

    Parameters
    ----------
    device : str
        ``host:port`` to bind (the part after ``udpin:``).
    dropped : Counter
        Where rejected datagrams are counted, by reason (the link's ``stats.dropped``).
    """

    def __init__(
        self, device: str, dropped: Counter[str], source_system: int = 255, source_component: int = 0
    ) -> None:
        self.dropped = dropped
        self.vehicle_addr: tuple[str, int] | None = None
        self._last_source: tuple[str, int] | None = None
        super().__init__(device, input=True, source_system=source_system, source_component=source_component)

    def accept_last_source(self) -> None:
        """Take the source of the datagram just read as the vehicle's (once; later calls keep it)."""
        if self.vehicle_addr is None and self._last_source is not None:
            self.vehicle_addr = self._last_source

    def recv(self, n: int | None = None) -> bytes:
        if self._parse_leftovers_first():
            return b""
        data = self._read_datagram()
        return b"" if data is None else data

    def _read_datagram(self) -> bytes | None:
        for _ in range(256):  # bounded: a flood from elsewhere must not hold the loop
            try:
                data, source = self.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return None
            if self.vehicle_addr is not None and source != self.vehicle_addr:
                self.dropped["foreign_source"] += 1
                continue
            self._last_source = source
            return data
        return None

    def write(self, buf: bytes) -> None:
        if self.vehicle_addr is None:
            return  # nobody accepted yet: an unauthenticated sender is told nothing
        try:
            self.port.sendto(buf, self.vehicle_addr)
        except OSError:
            pass  # as pymavlink's: a vehicle gone away is noticed by its silence
