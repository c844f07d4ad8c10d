"""Codec tests: CRC, COBS, every frame layout, and the decoder under fuzzing and fault injection."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actuator import protocol as p
from actuator.errors import PtcaError

_INT_RANGES = {"I": (0, 2**32 - 1), "H": (0, 2**16 - 1), "B": (0, 255)}


def _value(code: str) -> st.SearchStrategy:
    if code in _INT_RANGES:
        return st.integers(*_INT_RANGES[code])
    if code == "f":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    size = int(code[:-1])
    text = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=size)
    return text.filter(lambda s: len(s.encode()) <= size)


def frame_strategy(types=tuple(p.LAYOUTS)) -> st.SearchStrategy:
    """Any frame of the given types, with every field drawn over its whole wire range."""
    def one(t: int) -> st.SearchStrategy:
        lay = p.LAYOUTS[t]
        kw = {n: _value(c) for n, c in zip(lay.names, lay.codes, strict=True)}
        return st.builds(lay.cls, seq=st.integers(0, 0xFFFF), **kw)
    return st.one_of([one(t) for t in types])


def _same(a: p.Frame, b: p.Frame) -> bool:
    """Field-wise equality after float32 rounding, NaN equal to NaN."""
    if type(a) is not type(b) or a.seq != b.seq:
        return False
    lay = p.LAYOUTS[a.TYPE]
    for name, code in zip(lay.names, lay.codes, strict=True):
        x, y = getattr(a, name), getattr(b, name)
        if code == "f":
            x32 = struct.unpack("<f", struct.pack("<f", x))[0]
            if not (x32 == y or (math.isnan(x32) and math.isnan(y))):
                return False
        elif x != y:
            return False
    return True


def test_crc_check_value():
    assert p.crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value


def test_layout_table_matches_dataclasses_and_sizes():
    assert {lay.type for lay in p.LAYOUTS.values()} == set(p.FrameType)
    sizes = {lay.type: lay.body_size for lay in p.LAYOUTS.values()}
    assert sizes[p.FrameType.SAMPLE] == 30 and sizes[p.FrameType.HELLO_REPLY] == 59
    assert len(p.encode(p.Sample())) == 38  # what the bandwidth budget in docs/protocol.md assumes
    assert p.HOST_TO_RIG | p.RIG_TO_HOST == set(p.FrameType)


@settings(deadline=None)  # timing varies on a loaded CI machine; correctness does not
@given(st.binary(max_size=600))
def test_cobs_roundtrip(data):
    enc = p.cobs_encode(data)
    assert 0 not in enc
    assert p.cobs_decode(enc) == data


@settings(deadline=None)
@given(st.one_of(st.binary(max_size=600), st.binary(max_size=600).map(p.cobs_encode)))
def test_cobs_fast_path_equals_the_block_decoder(data):
    # cobs_decode's code walk against the plain block-by-block decoder, on valid and invalid input
    # (random bytes: codes running past the end, zeros inside, 0xFF blocks).
    assert p.cobs_decode(data) == p._cobs_decode_blocks(data)


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame_strategy())
def test_decoded_frame_is_the_dataclass_constructor_s(frame):
    # decode_payload fills the frozen dataclass's __dict__ directly; the result must be the object
    # the generated __init__ builds: equal (NaN fields compared as NaN), same repr, same field types.
    payload = p.cobs_decode(p.encode(frame)[:-1])
    out = p.decode_payload(payload)
    lay = p.LAYOUTS[int(frame.TYPE)]
    ref_vals = list(lay.struct.unpack(payload[:-2])[3:])
    for i, conv in lay.converters:
        ref_vals[i] = conv(ref_vals[i])
    ref = lay.cls(*ref_vals, seq=frame.seq)
    assert type(out) is type(ref) and _same(out, ref) and repr(out) == repr(ref)
    assert [type(getattr(out, n)) for n in lay.names] == [type(getattr(ref, n)) for n in lay.names]


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame_strategy())
def test_frame_roundtrip(frame):
    data = p.encode(frame)
    assert data.endswith(b"\x00") and data.count(0) == 1
    dec = p.FrameDecoder()
    (out,) = dec.feed(data)
    assert _same(frame, out)
    assert p.encode(out) == data
    assert dec.stats.frames_ok == 1 and dec.stats.garbage_bytes == 0


def test_decoded_types_are_typed():
    s = p.Sample(status=p.SampleStatus.STOPPED | p.SampleStatus(1 << 15))  # unknown bit kept
    (out,) = p.FrameDecoder().feed(p.encode(s))
    assert isinstance(out.status, p.SampleStatus) and out.status & p.SampleStatus.STOPPED
    assert int(out.status) == int(s.status)
    (info,) = p.FrameDecoder().feed(p.encode(p.HelloReply(capabilities=p.Capability.LDC, rig_id="rigé")))
    assert isinstance(info.capabilities, p.Capability) and info.rig_id == "rigé"


@pytest.mark.parametrize("frame", [
    p.SetPressure(pressure_mpa="high"), p.Hello(nonce=-1), p.Hello(nonce=2**32),
    p.Ack(acked_type=256), p.HelloReply(rig_id="x" * 17)])
def test_encode_rejects_bad_fields_with_ptca_error(frame):
    with pytest.raises(PtcaError):
        p.encode(frame)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.integers(1, 64))
def test_random_bytes_never_raise(data, chunk):
    dec = p.FrameDecoder()
    for i in range(0, len(data), chunk):
        dec.feed(data[i:i + chunk])
    assert dec.stats.bytes_in == len(data)
    assert dec.stats.frames_ok == 0 or len(data) >= 8  # a frame is at least 8 bytes


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.binary(max_size=80), frame_strategy()), min_size=1, max_size=12),
       st.binary(max_size=80), st.integers(1, 97))
def test_frames_in_garbage_are_all_recovered(items, trailer, chunk):
    """Garbage (which may hold 0x00 and partial frames) before every frame loses no frame."""
    stream = b"".join(g + p.encode(f) for g, f in items) + trailer
    dec = p.FrameDecoder()
    got: list[p.Frame] = []
    for i in range(0, len(stream), chunk):
        got += dec.feed(stream[i:i + chunk])
    want = [f for _, f in items]
    assert len(got) == len(want)
    assert all(_same(a, b) for a, b in zip(want, got, strict=True))


def test_fault_counters():
    good = p.encode(p.Sample(seq=1))
    payload = p.cobs_decode(good[:-1])
    bad_crc = p.cobs_encode(payload[:-1] + bytes([payload[-1] ^ 0x40])) + b"\x00"
    body = bytes([2]) + payload[1:-2]
    bad_version = p.cobs_encode(body + struct.pack("<H", p.crc16(body))) + b"\x00"
    body = bytes([1, 0x7E]) + payload[2:-2]
    unknown = p.cobs_encode(body + struct.pack("<H", p.crc16(body))) + b"\x00"
    body = payload[:-3]
    short = p.cobs_encode(body + struct.pack("<H", p.crc16(body))) + b"\x00"
    dec = p.FrameDecoder()
    assert dec.feed(bad_crc + bad_version + unknown + short + good[:20] + b"\x00") == []
    s = dec.stats
    assert (s.bad_crc, s.bad_version, s.unknown_type, s.bad_length) == (1, 1, 1, 1)
    assert s.last_bad_version == 2 and s.frames_ok == 0
    assert s.bad_cobs == 1  # the truncated frame: its last COBS block runs past the end
    assert s.garbage_bytes == s.bytes_in


def test_overlong_garbage_does_not_swallow_the_next_frame():
    dec = p.FrameDecoder()
    assert dec.feed(b"\x55" * 1000) == []
    assert dec.stats.overlong == 1 and len(dec._buf) <= p.MAX_ENCODED
    assert len(dec.feed(p.encode(p.Stop(seq=3)))) == 1


def test_seq_gaps_wrap_and_reset():
    dec = p.FrameDecoder()
    seqs = [65533, 65534, 65535, 0, 1, 4, 5]  # wrap, then 2 lost
    out = dec.feed(b"".join(p.encode(p.Heartbeat(seq=s)) for s in seqs))
    assert [f.seq for f in out] == seqs
    assert dec.stats.seq_gaps == 1 and dec.stats.frames_lost == 2
    dec.feed(p.encode(p.Heartbeat(seq=0)))  # a reboot: backwards, not 65530 lost frames
    assert dec.stats.seq_backwards == 1 and dec.stats.frames_lost == 2
    dec.reset_seq()
    dec.feed(p.encode(p.Heartbeat(seq=900)))
    assert dec.stats.seq_gaps == 1


def test_frame_encoder_stamps_seq():
    enc = p.FrameEncoder(first_seq=0xFFFF)
    out = p.FrameDecoder().feed(enc.encode(p.Stop(seq=77)) + enc.encode(p.Stop()))
    assert [f.seq for f in out] == [0xFFFF, 0]


def test_unwrapper():
    u = p.Unwrapper(32)
    assert u(2**32 - 10) == 2**32 - 10
    assert u(5) == 2**32 + 5
    assert u(2**32 - 1) == 2**32 - 1 + 0  # small step backwards stays backwards
    u16 = p.Unwrapper(16)
    assert [u16(x) for x in (65534, 1, 3)] == [65534, 65537, 65539]


def test_inductance_from_code():
    fref, c_pf, l_uh = 40e6, 330.0, 2.0
    f = 1 / (2 * math.pi * math.sqrt(l_uh * 1e-6 * c_pf * 1e-12))
    code = round(f / fref * 2**28)
    assert p.inductance_uh_from_code(code, fref, c_pf) == pytest.approx(l_uh, rel=1e-6)
    info = p.HelloReply(ldc_fref_hz=40_000_000, ldc_tank_pf=c_pf)
    assert info.inductance_uh(code) == pytest.approx(l_uh, rel=1e-6)
    assert math.isnan(p.inductance_uh_from_code(0, fref, c_pf))
    assert math.isnan(p.inductance_uh_from_code(code, 0, c_pf))


def test_docs_protocol_tables_match_layouts():
    """docs/protocol.md documents every frame byte by byte: keep its tables in step with LAYOUTS."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "protocol.md").read_text()
    sections = re.split(r"^#### ", text, flags=re.M)[1:]
    seen = set()
    for sec in sections:
        m = re.match(r"(\w+) \(0x([0-9A-F]{2})\)", sec)
        assert m, sec[:40]
        ftype = p.FrameType(int(m.group(2), 16))
        assert ftype.name == m.group(1)
        rows = re.findall(r"^\| (\d+) \| (\d+) \| (\w+(?:\[\d+\])?) \| `(\w+)` \|", sec, flags=re.M)
        lay = p.LAYOUTS[ftype]
        off = p.HEADER.size
        want = []
        for name, code in zip(lay.names, lay.codes, strict=True):
            size = struct.calcsize("<" + code)
            kind = {"I": "u32", "H": "u16", "B": "u8", "f": "f32"}.get(code, f"char[{size}]")
            want.append((str(off), str(size), kind, name))
            off += size
        assert rows == want, ftype.name
        assert f"{lay.body_size} B" in sec.splitlines()[0]
        seen.add(ftype)
    assert seen == set(p.FrameType)
