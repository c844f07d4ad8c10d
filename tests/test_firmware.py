"""Firmware tests: the C frame codec against actuator/protocol.py byte for byte, and the AVR builds.

The native part needs only gcc.  The AVR part needs Debian's toolchain
(``apt-get install -y arduino-mk arduino-core-avr gcc-avr avr-libc``) and skips, saying so, only
when /usr/share/arduino/Arduino.mk is missing.
"""

from __future__ import annotations

import os
import random
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from actuator import protocol as p

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"
ARDUINO_MK = Path("/usr/share/arduino/Arduino.mk")
C_ERRORS = {"bad_cobs": -1, "bad_length": -2, "bad_crc": -3, "bad_version": -4, "unknown_type": -5,
            "overlong": -6}
C_MAX_ENCODED = max(lay.struct.size for lay in p.LAYOUTS.values()) + 3  # PTCA_MAX_ENCODED

pytestmark = pytest.mark.firmware


@pytest.fixture(scope="module")
def codec(tmp_path_factory) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    exe = tmp_path_factory.mktemp("native") / "ptca_codec"
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o", str(exe),
                    str(FIRMWARE / "native" / "ptca_codec.c")], check=True, capture_output=True, text=True)
    return exe


def run(codec: Path, mode: str, lines: list[str]) -> list[str]:
    out = subprocess.run([str(codec), mode], input="\n".join(lines) + "\n", capture_output=True, text=True,
                         check=True, timeout=60)
    return out.stdout.splitlines()


def random_frame(rng: random.Random) -> p.Frame:
    lay = p.LAYOUTS[rng.choice(list(p.LAYOUTS))]
    kw: dict[str, object] = {}
    for name, code in zip(lay.names, lay.codes, strict=True):
        if code == "f":  # any bit pattern half the time (NaNs, infinities, denormals), else plain
            bits = struct.unpack("<f", rng.randbytes(4))[0]
            kw[name] = bits if rng.random() < 0.5 else rng.uniform(-1e3, 1e3)
        elif code.endswith("s"):
            kw[name] = "".join(rng.choice("abcXYZ019-_. é") for _ in range(rng.randint(0, 7)))
        else:
            kw[name] = rng.getrandbits({"I": 32, "H": 16, "B": 8}[code])
    return lay.cls(seq=rng.getrandbits(16), **kw)


def wire_line(data: bytes) -> str:
    """The codec's text form of a wire frame: 'TYPE SEQ v...' from the payload bytes themselves."""
    payload = p.cobs_decode(data[:-1])
    lay = p.LAYOUTS[payload[1]]
    fmt = "<BBH" + "".join("I" if c == "f" else c for c in lay.codes)
    vals = struct.unpack(fmt, payload[:-2])
    parts = [str(vals[1]), str(vals[2])]
    for code, v in zip(lay.codes, vals[3:], strict=True):
        parts.append((v.rstrip(b"\x00").hex() or "-") if code.endswith("s") else f"{v:x}")
    return " ".join(parts)


def test_header_compiles_as_c_and_cpp(tmp_path):
    header = FIRMWARE / "ptca_rig" / "ptca_frame.h"
    for cc, std in (("gcc", "-std=c99"), ("g++", "-std=c++11")):
        if shutil.which(cc) is None:
            pytest.skip(f"{cc} not installed")
        lang = "c" if cc == "gcc" else "c++"
        subprocess.run([cc, std, "-Wall", "-Wextra", "-Werror", "-pedantic", "-x", lang, "-fsyntax-only",
                        str(header)], check=True, capture_output=True)


def test_c_encoder_matches_python_byte_for_byte(codec):
    rng = random.Random(1234)
    frames = [random_frame(rng) for _ in range(3000)]
    wire = [p.encode(f) for f in frames]
    got = run(codec, "encode", [wire_line(w) for w in wire])
    assert len(got) == len(wire)
    for i, (g, w) in enumerate(zip(got, wire, strict=True)):
        assert g == w.hex(), f"frame {i} {frames[i]!r}"


def test_c_decoder_reads_python_frames(codec):
    rng = random.Random(99)
    wire = [p.encode(random_frame(rng)) for _ in range(3000)]
    got = run(codec, "decode", [w.hex() for w in wire])
    assert got == [wire_line(w) for w in wire]


def test_c_and_python_reject_corrupt_frames_for_the_same_reason(codec):
    rng = random.Random(7)
    chunks = []
    for _ in range(3000):
        w = bytearray(p.encode(random_frame(rng))[:-1])
        fault = rng.randrange(4)
        if fault == 0:  # flip a bit
            i = rng.randrange(len(w))
            w[i] ^= 1 << rng.randrange(8)
        elif fault == 1:  # truncate
            del w[rng.randrange(1, len(w)):]
        elif fault == 2:  # random bytes
            w = bytearray(rng.randbytes(rng.randint(1, 80)))
        else:  # valid COBS around a random payload with a good CRC (bad version/type/length)
            head = bytes([rng.choice([1, 1, 2]), rng.choice([*p.LAYOUTS, 0x42])])
            body = head + rng.randbytes(rng.randint(0, 60))
            w = bytearray(p.cobs_encode(body + struct.pack("<H", p.crc16(body))))
        chunks.append(bytes(w).replace(b"\x00", b"\x01"))  # one chunk: no delimiter inside
    got = run(codec, "decode", [c.hex() for c in chunks])
    for c, g in zip(chunks, got, strict=True):
        frame, reason = p.decode_chunk(c)
        if len(c) > C_MAX_ENCODED:  # the rig's buffer holds only the longest v1 frame
            reason = "overlong"
        want = wire_line(c + b"\x00") if frame is not None else f"ERR {C_ERRORS[reason]}"
        assert g == want, c.hex()


def test_c_stream_receiver_resynchronises(codec):
    rng = random.Random(5)
    frames = [p.encode(random_frame(rng)) for _ in range(200)]
    stream = b"".join(rng.randbytes(rng.randint(0, 20)) + b"\x00" + f for f in frames)
    got = [g for g in run(codec, "rx", [stream.hex()]) if not g.startswith("ERR")]
    assert got[-1] == "END"
    assert got[:-1] == [wire_line(f) for f in frames]


# ---- AVR --------------------------------------------------------------------------------------------
BOARDS = [("uno", "", 32256, 2048), ("mega", "atmega2560", 253952, 8192)]  # flash minus bootloader, RAM


@pytest.mark.slow
@pytest.mark.skipif(not ARDUINO_MK.exists(),
                    reason=f"AVR toolchain missing: {ARDUINO_MK} not found "
                           "(apt-get install -y arduino-mk arduino-core-avr gcc-avr avr-libc)")
@pytest.mark.parametrize(("board", "sub", "flash", "ram"), BOARDS, ids=[b[0] for b in BOARDS])
def test_sketch_builds_and_fits(tmp_path, board, sub, flash, ram):
    objdir = tmp_path / f"build-{board}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    res = subprocess.run(["make", "-C", str(FIRMWARE), f"BOARD_TAG={board}", f"BOARD_SUB={sub}",
                          f"OBJDIR={objdir}"], capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    sketch_warnings = [ln for ln in res.stderr.splitlines() if "ptca_rig" in ln and "warning" in ln]
    assert not sketch_warnings, sketch_warnings
    hexes = list(objdir.glob("*.hex"))
    elfs = list(objdir.glob("*.elf"))
    assert len(hexes) == 1 and hexes[0].stat().st_size > 1000 and len(elfs) == 1
    size = subprocess.run(["avr-size", "--format=berkeley", str(elfs[0])], capture_output=True, text=True,
                          check=True).stdout.splitlines()[1].split()
    text, data, bss = (int(x) for x in size[:3])
    print(f"{board}: program {text + data} B of {flash}, static RAM {data + bss} B of {ram}")
    assert text + data <= flash
    assert data + bss <= ram * 3 // 4  # leave a quarter of RAM for the stack (frames live there)
