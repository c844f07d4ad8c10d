"""Codec speed: µs per frame for encode and decode of SAMPLE frames (the 500 Hz × 8 rigs hot path).

Run: ``.venv/bin/python bench/bench_protocol.py [N]``.  Prints one line per measurement.
"""

from __future__ import annotations

import sys
import time

from actuator import protocol as p


def main(n: int = 20000) -> None:
    frames = [p.Sample(t_us=i * 2000, ldc_code=0x3A5_0000 + i, pressure_mpa=0.31, pressure_setpoint_mpa=0.3,
                       force_n=1.25, length_mm=100.0 + i * 1e-3, status=p.SampleStatus.LENGTH_PRESENT)
              for i in range(n)]
    enc = p.FrameEncoder()
    t0 = time.perf_counter()
    chunks = [enc.encode(f) for f in frames]
    t1 = time.perf_counter()
    print(f"encode SAMPLE: {(t1 - t0) / n * 1e6:.2f} us/frame ({len(chunks[0])} B)")
    stream = b"".join(chunks)
    for size in (38, 512, 4096):  # one frame per read, a typical pyserial read, a big backlog
        dec = p.FrameDecoder()
        t0 = time.perf_counter()
        got = 0
        for i in range(0, len(stream), size):
            got += len(dec.feed(stream[i:i + size]))
        t1 = time.perf_counter()
        assert got == n and dec.stats.seq_gaps == 0
        print(f"decode SAMPLE (reads of {size} B): {(t1 - t0) / n * 1e6:.2f} us/frame")
    budget = 500 * 8
    print(f"budget: {budget} frames/s -> {1e6 / budget:.0f} us/frame available")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20000)
