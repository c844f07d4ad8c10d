"""Rig serial protocol: frame layouts, COBS framing, CRC-16 and an incremental decoder.

One frame on the wire (see ``docs/protocol.md`` for every byte)::

    COBS( version:u8 | type:u8 | seq:u16 | body | crc:u16 ) 0x00

* All multi-byte fields are little-endian; floats are IEEE-754 float32.
* ``crc`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xor-out) over
  ``version .. body``; ``binascii.crc_hqx(data, 0xFFFF)`` computes exactly that, in C.
* COBS removes every 0x00 from the frame, so 0x00 is a pure delimiter: a receiver that starts
  mid-stream or sees garbage loses at most the frame in progress and resynchronises at the next 0x00.
* ``seq`` counts frames per direction (u16, wraps); gaps mean lost frames.

Frame layouts are data (:data:`LAYOUTS`): a table keyed by :class:`FrameType` of (field, struct
code) pairs, decoded into frozen dataclasses.  This module imports only the standard library.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from typing import Any, ClassVar

from actuator.errors import PtcaError

__all__ = [
    "PROTOCOL_VERSION", "HEADER", "MAX_PAYLOAD", "MAX_ENCODED", "WATCHDOG_MS", "DEFAULT_BAUD",
    "FrameType", "SampleStatus", "Capability", "ErrorCode", "ProtocolError",
    "Frame", "Hello", "SetPressure", "StageTarget", "Stop", "Heartbeat",
    "HelloReply", "Info", "Sample", "RigHeartbeat", "Ack", "Error",
    "LAYOUTS", "HOST_TO_RIG", "RIG_TO_HOST",
    "crc16", "cobs_encode", "cobs_decode", "encode", "decode_payload", "FrameEncoder",
    "FrameDecoder", "DecoderStats", "decode_chunk", "Unwrapper", "inductance_uh_from_code",
]

PROTOCOL_VERSION = 1
"""Bumped on any incompatible change of a layout; frames of another version are counted and dropped."""
HEADER = struct.Struct("<BBH")  # version, type, seq
_CRC = struct.Struct("<H")
MAX_PAYLOAD = 252
"""Largest header+body+crc in bytes; keeps every encoded frame within one COBS block (≤ 254)."""
MAX_ENCODED = MAX_PAYLOAD + 2
"""Largest COBS-encoded frame without its delimiter (bytes)."""
WATCHDOG_MS = 250
"""The rig vents when no valid host frame arrived for this long (ms)."""
DEFAULT_BAUD = 500_000
"""500 kBd is exact on a 16 MHz AVR (U2X) and leaves headroom for 500 Hz samples (38 B each)."""


class ProtocolError(PtcaError):
    """A frame cannot be built from user-supplied values (field out of range, string too long)."""


class FrameType(IntEnum):
    """Frame type byte.  Bit 7 set = rig → host; clear = host → rig."""

    HELLO = 0x01
    SET_PRESSURE = 0x02
    STAGE_TARGET = 0x03
    STOP = 0x04
    HEARTBEAT = 0x05
    HELLO_REPLY = 0x81
    SAMPLE = 0x82
    RIG_HEARTBEAT = 0x83
    ACK = 0x84
    ERROR = 0x85


class SampleStatus(IntFlag):
    """Status bits (u16) in SAMPLE and RIG_HEARTBEAT."""

    WATCHDOG_TRIPPED = 1 << 0  # host silent > watchdog: valve vented; cleared by next SET_PRESSURE
    STOPPED = 1 << 1           # STOP received: valve vented, stage halted; cleared by next HELLO
    LOADCELL_PRESENT = 1 << 2  # force_n is a measurement (else NaN)
    LENGTH_PRESENT = 1 << 3    # length_mm is a measurement (else NaN)
    LDC_ERROR = 1 << 4         # LDC1614 error bits set or chip not answering; ldc_code unreliable
    OVERPRESSURE = 1 << 5      # measured pressure above the rig's limit: valve vented
    STAGE_MOVING = 1 << 6      # linear stage has not reached its target
    SETPOINT_CLAMPED = 1 << 7  # last SET_PRESSURE was outside [0, limit] and was clamped
    TX_OVERFLOW = 1 << 8       # the rig dropped outgoing frames (UART busy) since the last sample
    HOST_SEEN = 1 << 9         # a HELLO has been received since boot


class Capability(IntFlag):
    """What a rig has (u16 in HELLO_REPLY)."""

    LDC = 1 << 0
    LOADCELL = 1 << 1
    LENGTH = 1 << 2
    STAGE = 1 << 3
    VALVE = 1 << 4
    PRESSURE_SENSOR = 1 << 5
    INDUCTANCE_ON_RIG = 1 << 6  # the rig fills inductance_uh itself (else NaN: host computes)
    SIMULATED = 1 << 7


class ErrorCode(IntEnum):
    """Codes carried by ERROR frames (u8)."""

    BAD_CRC = 1               # rig received a frame whose CRC failed
    BAD_LENGTH = 2            # body length does not match the type's layout
    UNKNOWN_TYPE = 3
    BAD_VERSION = 4           # detail = the rig's version
    PRESSURE_CLAMPED = 5      # detail = requested MPa; applied clamp(value, 0, limit)
    STAGE_OUT_OF_RANGE = 6    # detail = requested mm; target clamped to travel
    REFUSED_STOPPED = 7       # command ignored: rig is STOPPED (send HELLO to start a session)
    NOT_SUPPORTED = 8         # rig lacks the hardware (e.g. STAGE_TARGET without a stage)
    BAD_VALUE = 9             # NaN/inf or negative speed; detail = the value


@dataclass(frozen=True, kw_only=True)
class Frame:
    """Base of every frame.  ``seq`` is the u16 sequence number of its direction."""

    TYPE: ClassVar[FrameType]
    seq: int = 0


@dataclass(frozen=True)
class Hello(Frame):
    """Host → rig: start a session.  The rig answers HELLO_REPLY echoing ``nonce``."""

    TYPE: ClassVar[FrameType] = FrameType.HELLO
    nonce: int = 0           # u32 chosen by the host, echoed so stale replies are ignored
    sample_rate_hz: int = 0  # u16 requested rate; 0 = keep the rig's current rate


@dataclass(frozen=True)
class SetPressure(Frame):
    """Host → rig: command the valve; clamped by the rig to [0, pressure_limit_mpa]."""

    TYPE: ClassVar[FrameType] = FrameType.SET_PRESSURE
    pressure_mpa: float = 0.0


@dataclass(frozen=True)
class StageTarget(Frame):
    """Host → rig: move the linear stage to ``length_mm`` at ``speed_mm_s``."""

    TYPE: ClassVar[FrameType] = FrameType.STAGE_TARGET
    length_mm: float = 0.0
    speed_mm_s: float = 0.0


@dataclass(frozen=True)
class Stop(Frame):
    """Host → rig: vent the valve and halt the stage; latched until the next HELLO."""

    TYPE: ClassVar[FrameType] = FrameType.STOP


@dataclass(frozen=True)
class Heartbeat(Frame):
    """Host → rig: keeps the watchdog fed when there is nothing else to say."""

    TYPE: ClassVar[FrameType] = FrameType.HEARTBEAT
    host_time_ms: int = 0  # u32, host monotonic ms (wraps); for logs only


@dataclass(frozen=True)
class HelloReply(Frame):
    """Rig → host: who the rig is; sent in answer to HELLO."""

    TYPE: ClassVar[FrameType] = FrameType.HELLO_REPLY
    nonce: int = 0                  # u32 echo of the HELLO's nonce
    boot_id: int = 0                # u32 random per boot: a new value means the rig rebooted
    protocol_version: int = PROTOCOL_VERSION  # u8 (same as the header's; kept for logs)
    firmware_version: str = ""      # ≤ 16 bytes UTF-8
    rig_id: str = ""                # ≤ 16 bytes UTF-8, serial / name of the rig
    sample_rate_hz: int = 0         # u16 actual SAMPLE rate
    capabilities: Capability = Capability(0)
    ldc_fref_hz: int = 0            # u32 effective LDC1614 reference (after dividers × FIN_SEL)
    ldc_tank_pf: float = math.nan   # tank capacitance, pF
    pressure_limit_mpa: float = 0.0
    watchdog_ms: int = WATCHDOG_MS  # u16

    def inductance_uh(self, code: int) -> float:
        """Inductance in µH for a raw LDC1614 code, with this rig's clock and capacitance."""
        return inductance_uh_from_code(code, self.ldc_fref_hz, self.ldc_tank_pf)


Info = HelloReply
"""Alias: the hello reply is the rig's info record."""


@dataclass(frozen=True)
class Sample(Frame):
    """Rig → host at ``sample_rate_hz``: one synchronous reading of every sensor."""

    TYPE: ClassVar[FrameType] = FrameType.SAMPLE
    t_us: int = 0                       # u32 rig clock, µs, wraps every 71.6 min (see Unwrapper)
    ldc_code: int = 0                   # u32 raw LDC1614 DATA0 (28 bit); 0 if absent
    inductance_uh: float = math.nan     # µH if the rig computes it, else NaN
    pressure_mpa: float = math.nan      # measured, MPa
    pressure_setpoint_mpa: float = 0.0  # what the valve is commanded now, MPa
    force_n: float = math.nan           # load cell, N; NaN if absent
    length_mm: float = math.nan         # stage / laser, mm; NaN if absent
    status: SampleStatus = SampleStatus(0)


@dataclass(frozen=True)
class RigHeartbeat(Frame):
    """Rig → host once per second: rig-side health counters (u16 each, saturating)."""

    TYPE: ClassVar[FrameType] = FrameType.RIG_HEARTBEAT
    t_us: int = 0
    status: SampleStatus = SampleStatus(0)
    rx_ok: int = 0
    rx_bad: int = 0          # bad CRC / length / type / version / COBS
    tx_dropped: int = 0      # frames not sent because the UART was busy
    watchdog_trips: int = 0


@dataclass(frozen=True)
class Ack(Frame):
    """Rig → host: a command was applied."""

    TYPE: ClassVar[FrameType] = FrameType.ACK
    acked_type: int = 0  # u8 FrameType of the command
    acked_seq: int = 0   # u16 its seq


@dataclass(frozen=True)
class Error(Frame):
    """Rig → host: a command was rejected or altered."""

    TYPE: ClassVar[FrameType] = FrameType.ERROR
    code: int = 0        # u8 ErrorCode (kept as int when unknown to this host)
    ref_type: int = 0    # u8 type of the offending frame (0 if unknown)
    ref_seq: int = 0     # u16 its seq
    detail: float = math.nan  # meaning depends on code (see ErrorCode)


# ---- layouts as data -----------------------------------------------------------------------------
# Per type: (field, struct code) in wire order.  's' fields are NUL-padded UTF-8.
_LAYOUT_SPEC: dict[FrameType, tuple[type[Frame], tuple[tuple[str, str], ...]]] = {
    FrameType.HELLO: (Hello, (("nonce", "I"), ("sample_rate_hz", "H"))),
    FrameType.SET_PRESSURE: (SetPressure, (("pressure_mpa", "f"),)),
    FrameType.STAGE_TARGET: (StageTarget, (("length_mm", "f"), ("speed_mm_s", "f"))),
    FrameType.STOP: (Stop, ()),
    FrameType.HEARTBEAT: (Heartbeat, (("host_time_ms", "I"),)),
    FrameType.HELLO_REPLY: (HelloReply, (
        ("nonce", "I"), ("boot_id", "I"), ("protocol_version", "B"), ("firmware_version", "16s"),
        ("rig_id", "16s"), ("sample_rate_hz", "H"), ("capabilities", "H"), ("ldc_fref_hz", "I"),
        ("ldc_tank_pf", "f"), ("pressure_limit_mpa", "f"), ("watchdog_ms", "H"))),
    FrameType.SAMPLE: (Sample, (
        ("t_us", "I"), ("ldc_code", "I"), ("inductance_uh", "f"), ("pressure_mpa", "f"),
        ("pressure_setpoint_mpa", "f"), ("force_n", "f"), ("length_mm", "f"), ("status", "H"))),
    FrameType.RIG_HEARTBEAT: (RigHeartbeat, (
        ("t_us", "I"), ("status", "H"), ("rx_ok", "H"), ("rx_bad", "H"), ("tx_dropped", "H"),
        ("watchdog_trips", "H"))),
    FrameType.ACK: (Ack, (("acked_type", "B"), ("acked_seq", "H"))),
    FrameType.ERROR: (Error, (("code", "B"), ("ref_type", "B"), ("ref_seq", "H"), ("detail", "f"))),
}

def _text(raw: bytes) -> str:
    return raw.rstrip(b"\x00").decode("utf-8", "replace")


# Decoded ints become these types (IntFlag keeps unknown bits, so decoding never raises).
_CONVERT = {"status": SampleStatus, "capabilities": Capability}


@dataclass(frozen=True)
class Layout:
    """One frame type's wire layout: a compiled struct for header+body and the field names."""

    type: FrameType
    cls: type[Frame]
    names: tuple[str, ...]
    codes: tuple[str, ...]
    struct: struct.Struct = field(repr=False)
    converters: tuple[tuple[int, Callable[[Any], Any]], ...] = ()  # (body index, raw -> typed value)
    has_text: bool = False

    @property
    def body_size(self) -> int:
        """Body length in bytes (without header and CRC)."""
        return self.struct.size - HEADER.size


def _build_layouts() -> dict[int, Layout]:
    out: dict[int, Layout] = {}
    for ftype, (cls, spec) in _LAYOUT_SPEC.items():
        names = tuple(n for n, _ in spec)
        declared = tuple(f.name for f in fields(cls) if f.name != "seq")
        if names != declared or cls.TYPE is not ftype:  # the table and the dataclass must agree
            raise AssertionError(f"layout of {ftype.name} disagrees with {cls.__name__}")
        st = struct.Struct("<BBH" + "".join(c for _, c in spec))
        if st.size + _CRC.size > MAX_PAYLOAD:
            raise AssertionError(f"{ftype.name} is too long")
        codes = tuple(c for _, c in spec)
        conv = tuple((i, _text if c.endswith("s") else _CONVERT[n]) for i, (n, c) in enumerate(spec)
                     if c.endswith("s") or n in _CONVERT)
        out[int(ftype)] = Layout(ftype, cls, names, codes, st, conv, any(c.endswith("s") for c in codes))
    return out


LAYOUTS: dict[int, Layout] = _build_layouts()
"""Wire layout per frame type value."""
HOST_TO_RIG = frozenset(t for t in FrameType if t < 0x80)
RIG_TO_HOST = frozenset(t for t in FrameType if t >= 0x80)


# ---- CRC and COBS --------------------------------------------------------------------------------
def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value of b"123456789" is 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no delimiter appended).  Splitting on zeros keeps it in C loops."""
    out = bytearray()
    for chunk in data.split(b"\x00"):
        # A run longer than 254 non-zero bytes needs 0xFF blocks with no implied zero.
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; ``None`` if ``data`` is not valid COBS."""
    if 0 in data:  # one C-speed scan instead of one per block (a chunk split on 0x00 never has one)
        return None
    # Without 0xFF blocks the decoded bytes are ``data[1:]`` with every later code byte turned into
    # the zero it stands for: walk the codes (a few per frame), then one copy (~3x the block loop).
    buf = bytearray(data)
    i, n = 0, len(data)
    while i < n:
        code = buf[i]
        if code == 0xFF:
            return _cobs_decode_blocks(data)
        if i:
            buf[i] = 0
        i += code
    if i != n:  # the last block runs past the end
        return None
    return bytes(buf[1:])


def _cobs_decode_blocks(data: bytes) -> bytes | None:
    """Block-by-block COBS decoding (the general case: 0xFF blocks carry no implied zero)."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        j = i + code
        if code == 0 or j > n:
            return None
        block = data[i + 1:j]
        if 0 in block:
            return None
        out += block
        i = j
        if code != 0xFF and i < n:  # a 0xFF block carries no implied zero
            out.append(0)
    return bytes(out)


def _pack_value(name: str, code: str, value: object) -> object:
    if code.endswith("s"):
        raw = str(value).encode("utf-8")
        if len(raw) > int(code[:-1]):
            raise ProtocolError(f"field {name!r}: {value!r} is longer than {code[:-1]} bytes")
        return raw
    try:
        return float(value) if code == "f" else int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"field {name!r}: {exc}") from None


def _payload(frame: Frame, seq: int) -> bytes:
    lay = LAYOUTS[int(frame.TYPE)]
    try:
        if lay.has_text:
            raise struct.error("text fields take the checked path")
        payload = lay.struct.pack(PROTOCOL_VERSION, lay.type, seq & 0xFFFF,
                                  *[getattr(frame, n) for n in lay.names])
    except (struct.error, OverflowError):  # slow path: validate field by field, name the culprit
        values = [_pack_value(n, c, getattr(frame, n)) for n, c in zip(lay.names, lay.codes, strict=True)]
        try:
            payload = lay.struct.pack(PROTOCOL_VERSION, lay.type, seq & 0xFFFF, *values)
        except (struct.error, OverflowError) as exc:
            raise ProtocolError(f"cannot encode {type(frame).__name__}: {exc}") from None
    return payload + _CRC.pack(crc16(payload))


def encode(frame: Frame) -> bytes:
    """A complete frame for ``frame`` (COBS, CRC, trailing 0x00), using ``frame.seq``.

    Raises :class:`ProtocolError` when a field does not fit its wire type.
    """
    return cobs_encode(_payload(frame, frame.seq)) + b"\x00"


class FrameEncoder:
    """Stamps consecutive sequence numbers (one instance per direction) and encodes."""

    def __init__(self, first_seq: int = 0) -> None:
        self.next_seq = first_seq & 0xFFFF

    def encode(self, frame: Frame) -> bytes:
        """Encode ``frame`` with the next sequence number (its own ``seq`` is ignored)."""
        data = cobs_encode(_payload(frame, self.next_seq)) + b"\x00"
        self.next_seq = (self.next_seq + 1) & 0xFFFF
        return data


def _flag_cache(flag: type[IntFlag]) -> Callable[[int], IntFlag]:
    """``flag(raw)`` memoised: constructing an IntFlag costs ~1.3 µs, a dict hit ~50 ns.  Bounded:
    beyond 4096 distinct values (corrupt-but-CRC-valid streams) it just constructs."""
    cache: dict[int, IntFlag] = {}
    get = cache.get

    def conv(raw: int) -> IntFlag:
        v = get(raw)
        if v is None:
            v = flag(raw)
            if len(cache) < 4096:
                cache[raw] = v
        return v

    return conv


def _maker(lay: Layout) -> Callable[[tuple], Frame]:
    """A constructor of ``lay.cls`` from an unpacked (version, type, seq, *body) tuple that fills the
    frozen dataclass's ``__dict__`` directly (the generated ``__init__`` sets each field through
    ``object.__setattr__``: ~6 µs for a SAMPLE, this ~1 µs).  The values come from ``struct`` with
    their wire types, and the frame classes validate nothing in ``__init__``, so the object is the
    one ``cls(*body, seq=seq)`` builds (tests compare the two for every layout)."""
    cls, names = lay.cls, ("seq", *lay.names)
    new = object.__new__
    convs = tuple((i + 1, _flag_cache(c) if isinstance(c, type) and issubclass(c, IntFlag) else c)
                  for i, c in lay.converters)

    def make(vals: tuple) -> Frame:
        obj = new(cls)
        if convs:
            vals = list(vals[2:])
            for i, conv in convs:
                vals[i] = conv(vals[i])
            obj.__dict__.update(zip(names, vals, strict=True))
        else:
            obj.__dict__.update(zip(names, vals[2:], strict=True))
        return obj

    return make


_MAKERS: dict[int, Callable[[tuple], Frame]] = {t: _maker(lay) for t, lay in LAYOUTS.items()}


def decode_payload(payload: bytes) -> Frame:
    """Decode an un-COBSed payload whose CRC has been checked.  Raises ``KeyError``/``struct.error``."""
    t = payload[1]
    return _MAKERS[t](LAYOUTS[t].struct.unpack(payload[:-2]))


@dataclass
class DecoderStats:
    """Counters of one :class:`FrameDecoder` (monotonic, never reset by the decoder)."""

    frames_ok: int = 0
    bytes_in: int = 0
    bad_cobs: int = 0
    bad_crc: int = 0
    bad_length: int = 0       # CRC fine but body size does not match the type (or < header)
    unknown_type: int = 0
    bad_version: int = 0
    overlong: int = 0         # more than MAX_ENCODED bytes without a delimiter
    garbage_bytes: int = 0    # bytes of everything rejected above
    seq_gaps: int = 0         # number of gaps in the sequence
    frames_lost: int = 0      # sum of gap sizes (forward gaps < 32768 only)
    seq_backwards: int = 0    # seq repeated or jumped back (rig reboot, reordering)
    resynced: int = 0         # frames recovered from behind garbage with no delimiter between
    last_bad_version: int | None = None


class FrameDecoder:
    """Incremental decoder: feed any byte chunks, get complete frames.  Never raises on input."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buf = b""
        self._last_seq: int | None = None

    def reset_seq(self) -> None:
        """Forget the last sequence number (after a reboot or reconnect) so no gap is reported."""
        self._last_seq = None

    def feed(self, data: bytes) -> list[Frame]:
        """Consume ``data``; return the frames it completed, in order."""
        st = self.stats
        st.bytes_in += len(data)
        parts = (self._buf + data).split(b"\x00") if self._buf else data.split(b"\x00")
        tail = parts.pop()
        if len(tail) > MAX_ENCODED:  # no delimiter for too long: keep only what could be a frame
            st.overlong += 1
            st.garbage_bytes += len(tail) - MAX_ENCODED
            tail = tail[-MAX_ENCODED:]
        self._buf = tail
        out: list[Frame] = []
        for enc in parts:
            if enc:
                frame = self._one(enc)
                if frame is not None:
                    out.append(frame)
        return out

    def _one(self, enc: bytes) -> Frame | None:
        st = self.stats
        frame, reason = decode_chunk(enc)
        if frame is None:
            # Garbage glued in front of a frame (no delimiter between them) would cost that frame:
            # every type has a fixed encoded length, so try the few suffixes of those lengths.
            for n in _ENCODED_LENGTHS:
                if n < len(enc):
                    frame, _ = decode_chunk(enc[-n:])
                    if frame is not None:
                        st.resynced += 1
                        st.garbage_bytes += len(enc) - n
                        break
            else:
                setattr(st, reason, getattr(st, reason) + 1)
                st.garbage_bytes += len(enc) + 1
                if reason == "bad_version":
                    st.last_bad_version = cobs_decode(enc)[0]  # type: ignore[index]
                return None
        st.frames_ok += 1
        if self._last_seq is not None:
            gap = (frame.seq - self._last_seq - 1) & 0xFFFF
            if gap:
                if gap < 0x8000:
                    st.seq_gaps += 1
                    st.frames_lost += gap
                else:
                    st.seq_backwards += 1
        self._last_seq = frame.seq
        return frame


_ENCODED_LENGTHS = sorted({lay.struct.size + _CRC.size + 1 for lay in LAYOUTS.values()}, reverse=True)


def decode_chunk(enc: bytes) -> tuple[Frame | None, str]:
    """Decode one delimiter-free chunk: (frame, "") or (None, name of the failing check)."""
    if len(enc) > MAX_ENCODED:
        return None, "overlong"
    payload = cobs_decode(enc)
    if payload is None:
        return None, "bad_cobs"
    if len(payload) < HEADER.size + _CRC.size:
        return None, "bad_length"
    if crc16(payload[:-2]) != _CRC.unpack_from(payload, len(payload) - 2)[0]:
        return None, "bad_crc"
    if payload[0] != PROTOCOL_VERSION:
        return None, "bad_version"
    lay = LAYOUTS.get(payload[1])
    if lay is None:
        return None, "unknown_type"
    if len(payload) != lay.struct.size + _CRC.size:
        return None, "bad_length"
    return decode_payload(payload), ""


class Unwrapper:
    """Extends a wrapping unsigned counter (u32 µs timestamps, u16 seq) to a monotonic int.

    Steps are taken modulo 2**bits as the shortest signed distance, so small backwards jumps stay
    backwards.  ``Unwrapper(32)(t_us)`` returns µs since the first sample's epoch.
    """

    def __init__(self, bits: int = 32) -> None:
        self.mod = 1 << bits
        self.half = self.mod >> 1
        self.value: int | None = None

    def __call__(self, raw: int) -> int:
        if self.value is None:
            self.value = int(raw)
        else:
            step = (int(raw) - self.value) % self.mod
            self.value += step - self.mod if step >= self.half else step
        return self.value


def inductance_uh_from_code(code: int, fref_hz: float, tank_pf: float) -> float:
    """Inductance (µH) from an LDC1614 code: f = code·f_ref/2^28, L = 1/((2πf)²·C).  NaN if absent."""
    if code <= 0 or not fref_hz > 0 or not tank_pf > 0:
        return math.nan
    f = (code & 0x0FFFFFFF) * fref_hz / (1 << 28)
    if f <= 0:
        return math.nan
    return 1e6 / ((2.0 * math.pi * f) ** 2 * tank_pf * 1e-12)
