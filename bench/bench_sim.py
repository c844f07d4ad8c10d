"""Simulator benchmark: speed × real time, real-time pacing jitter, 8 rigs in one process.

    .venv/bin/python bench/bench_sim.py [--seconds 10]

1. sim speed: one rig at 500 Hz — physics + sensors only (``RigPlant.step``), and with the protocol
   (``VirtualRig.step``: SAMPLE encoding into an in-process pipe, heartbeats, watchdog).
2. real-time jitter: ``ptca sim rig`` with one rig on a pty; a pyserial host keeps the session
   alive and timestamps every SAMPLE on arrival.  Reported: the rig's step lateness behind its
   deadline (``--stats``) and the host-side inter-arrival jitter |Δt − 2 ms|.
3. eight rigs in one ``ptca sim rig`` process (one pacer thread), a host reading every port.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actuator import protocol as p  # noqa: E402
from sim.plant import RigConfig, RigPlant  # noqa: E402
from sim.rig import VirtualRig  # noqa: E402

PTCA = str(Path(sys.executable).with_name("ptca"))


def speed_physics(seconds: float) -> float:
    plant = RigPlant(RigConfig(fixture="isobaric", sample_rate_hz=500))
    plant.set_pressure(0.4)
    plant.set_stage(170.0, 20.0)
    n = int(seconds * 500)
    t = time.perf_counter()
    for _ in range(n):
        plant.step()
    return seconds / (time.perf_counter() - t)


def speed_protocol(seconds: float) -> float:
    rig = VirtualRig(RigConfig(fixture="isobaric", sample_rate_hz=500))
    host = rig.open_pipe()
    host.open()
    host.send(p.Hello(nonce=1))
    host.send(p.SetPressure(pressure_mpa=0.4))
    n = int(seconds * 500)
    t = time.perf_counter()
    for i in range(n):
        rig.step()
        if i % 50 == 0:
            host.send(p.Heartbeat())
            host.recv_batch(0.0, 100_000)
    el = time.perf_counter() - t
    return seconds / el


class _Reader(threading.Thread):
    """pyserial host on one port: hello, heartbeats every 100 ms, arrival times of SAMPLEs."""

    def __init__(self, path: str, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        import serial

        self.ser = serial.Serial(path, p.DEFAULT_BAUD, timeout=0.02)
        self.stop_ev = stop
        self.arrivals: list[int] = []
        self.t_us: list[int] = []
        self.tripped = 0

    def run(self) -> None:
        dec = p.FrameDecoder()
        enc = p.FrameEncoder()
        self.ser.write(enc.encode(p.Hello(nonce=3, sample_rate_hz=500)))
        last_hb = time.monotonic()
        while not self.stop_ev.is_set():
            data = self.ser.read(max(1, self.ser.in_waiting))  # returns as soon as a byte is there
            now = time.monotonic_ns()
            for f in dec.feed(data):
                if isinstance(f, p.Sample):
                    self.arrivals.append(now)
                    self.t_us.append(f.t_us)
                    if f.status & p.SampleStatus.WATCHDOG_TRIPPED:
                        self.tripped += 1
            if time.monotonic() - last_hb > 0.1:
                self.ser.write(enc.encode(p.Heartbeat()))
                last_hb = time.monotonic()
        self.ser.close()


def run_rigs(n_rigs: int, seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "rigs.json"
        cfg.write_text(json.dumps({"rigs": [{"id": f"a{i + 1}", "fixture": "isometric", "seed": i}
                                            for i in range(n_rigs)],
                                   "crosstalk": {"matrix": [[0.0 if i == j else 0.01 for j in range(n_rigs)]
                                                            for i in range(n_rigs)]}}))
        proc = subprocess.Popen([PTCA, "sim", "rig", str(cfg), "--stats", "--duration", str(seconds + 1.5)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
        paths = [proc.stdout.readline().split()[1] for _ in range(n_rigs)]
        stop = threading.Event()
        readers = [_Reader(pth, stop) for pth in paths]
        for r in readers:
            r.start()
        time.sleep(seconds + 0.5)  # the measurement window itself (not synchronisation)
        stop.set()
        for r in readers:
            r.join(2.0)
        _, err = proc.communicate(timeout=30)
    m = re.search(r"(\d+) steps, (\d+) deadline misses, lateness p50 ([\d.]+) ms "
                  r"p99 ([\d.]+) ms max ([\d.]+)", err)
    out = {"rig_steps": int(m.group(1)), "misses": int(m.group(2)), "late_p50_ms": float(m.group(3)),
           "late_p99_ms": float(m.group(4)), "late_max_ms": float(m.group(5))} if m else {"stderr": err}
    jit = []
    gaps = 0
    for r in readers:
        a = np.asarray(r.arrivals[100:], dtype=np.int64)  # skip the start-up
        tu = np.asarray(r.t_us[100:], dtype=np.int64)
        if a.size > 2:
            jit.append(np.abs(np.diff(a) / 1e6 - 2.0))
            gaps += int(np.sum(np.diff(tu) != 2000))
    j = np.concatenate(jit) if jit else np.zeros(1)
    out.update(host_jitter_p50_ms=float(np.percentile(j, 50)), host_jitter_p99_ms=float(np.percentile(j, 99)),
               samples=int(sum(len(r.arrivals) for r in readers)), t_us_gaps=gaps,
               watchdog_trips=sum(r.tripped for r in readers))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated/measured seconds per test")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"# bench_sim  (cores {os.cpu_count()}, load average {load:.2f})")
    phys = speed_physics(args.seconds * 5)
    proto = speed_protocol(args.seconds * 5)
    print(f"{'sim speed, 1 rig @500 Hz, physics+sensors':52s} {phys:8.1f} x real time   (target >= 50)")
    print(f"{'sim speed, 1 rig @500 Hz, + protocol frames':52s} {proto:8.1f} x real time")
    one = run_rigs(1, args.seconds)
    eight = run_rigs(8, args.seconds)
    print(f"{'':52s} {'1 rig':>12s} {'8 rigs':>12s}")
    for key, label in (("late_p50_ms", "step lateness p50 (ms)"), ("late_p99_ms", "step lateness p99 (ms)"),
                       ("late_max_ms", "step lateness max (ms)"), ("misses", "deadline misses (> 1 period)"),
                       ("rig_steps", "steps"),
                       ("host_jitter_p50_ms", "host inter-arrival |dt-2ms| p50 (ms)"),
                       ("host_jitter_p99_ms", "host inter-arrival |dt-2ms| p99 (ms)"),
                       ("samples", "samples received (all ports)"), ("t_us_gaps", "rig-time gaps in samples"),
                       ("watchdog_trips", "samples with WATCHDOG_TRIPPED")):
        a, b = one.get(key, "?"), eight.get(key, "?")
        fa = f"{a:12.3f}" if isinstance(a, float) else f"{a!s:>12s}"
        fb = f"{b:12.3f}" if isinstance(b, float) else f"{b!s:>12s}"
        print(f"{label:52s} {fa} {fb}")


if __name__ == "__main__":
    main()
