"""Simulator benchmark: speed × real time, real-time pacing jitter, 8 rigs in one process.

    .venv/bin/python bench/bench_sim.py [--seconds 10] [--repeat N] [--spin-us US]
                                        [--realtime-priority N] [--host-realtime-priority N]
                                        [--floor] [--no-speed]

1. sim speed: one rig at 500 Hz — physics + sensors only (``RigPlant.step``), and with the protocol
   (``VirtualRig.step``: SAMPLE encoding into an in-process pipe, heartbeats, watchdog).
2. real-time jitter: ``ptca sim rig`` with one rig on a pty; a pyserial host keeps the session
   alive and timestamps every SAMPLE on arrival.  Reported separately:
   * rig side (``--stats``, ``--timing-log``): when the frames went out against their absolute
     deadline (write lateness) and |interval between writes − 2 ms| (write jitter);
   * host side: inter-arrival jitter |Δt − 2 ms| of the SAMPLEs, and the host's wake-up latency
     (arrival − the rig's write time of the same frame: both are ``time.monotonic``);
   * the CPU the rig process used (% of one core) and the scheduling its pacer got;
   * the machine during the run: load average, busy and steal (%, /proc/stat) — on a shared VM the
     hypervisor's steal and the other tenants' load decide the p99 more than anything in the rig.
3. eight rigs in one ``ptca sim rig`` process (one pacer thread), a host reading every port.
4. ``--floor``: the same host against a bare writer process (no physics, no Python in the way between
   deadline and write but a spin) — the machine's own floor for the host-side figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import select
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actuator import protocol as p  # noqa: E402
from actuator.realtime import cpu_times, machine_share  # noqa: E402
from sim.plant import RigConfig, RigPlant  # noqa: E402
from sim.rig import VirtualRig, enter_realtime  # noqa: E402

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


class _Port:
    """One pyserial port of the host: decoder, arrival times and rig timestamps of its SAMPLEs."""

    def __init__(self, path: str) -> None:
        import serial

        self.ser = serial.Serial(path, p.DEFAULT_BAUD, timeout=0)
        self.dec = p.FrameDecoder()
        self.enc = p.FrameEncoder()
        self.arrivals: list[int] = []
        self.t_us: list[int] = []
        self.tripped = 0


class _Host(threading.Thread):
    """pyserial host on every port from one thread (``select`` on all of them, so the host's own
    figures are not made of GIL hand-overs between reader threads): HELLO, a HEARTBEAT every 100 ms,
    the arrival time of every SAMPLE (``time.monotonic_ns`` right after the read that completed it)."""

    def __init__(self, paths: list[str], stop: threading.Event, priority: int = 0) -> None:
        super().__init__(daemon=True)
        self.ports = [_Port(pth) for pth in paths]
        self.stop_ev = stop
        self.priority = priority
        self.sched = "SCHED_OTHER"

    def run(self) -> None:
        self.sched, restore = enter_realtime(self.priority)
        try:
            self._run()
        finally:
            restore()

    def _run(self) -> None:
        by_fd = {pt.ser.fileno(): pt for pt in self.ports}
        fds = list(by_fd)
        for pt in self.ports:
            pt.ser.write(pt.enc.encode(p.Hello(nonce=3, sample_rate_hz=500)))
        last_hb = time.monotonic()
        while not self.stop_ev.is_set():
            ready, _, _ = select.select(fds, [], [], 0.02)
            for fd in ready:
                pt = by_fd[fd]
                data = pt.ser.read(max(1, pt.ser.in_waiting))
                now = time.monotonic_ns()
                for f in pt.dec.feed(data):
                    if isinstance(f, p.Sample):
                        pt.arrivals.append(now)
                        pt.t_us.append(f.t_us)
                        if f.status & p.SampleStatus.WATCHDOG_TRIPPED:
                            pt.tripped += 1
            if time.monotonic() - last_hb > 0.1:
                for pt in self.ports:
                    pt.ser.write(pt.enc.encode(p.Heartbeat()))
                last_hb = time.monotonic()
        for pt in self.ports:
            pt.ser.close()


_STATS = re.compile(r"(\d+) steps, (\d+) deadline misses, lateness p50 ([\d.]+) ms p99 ([\d.]+) ms max "
                    r"([\d.]+) ms; write lateness p50 ([\d.]+) ms p99 ([\d.]+) ms max ([\d.]+) ms; write "
                    r"jitter p50 ([\d.]+) ms p99 ([\d.]+) ms max ([\d.]+) ms; cpu ([\d.]+) s in ([\d.]+) s "
                    r"\(([\d.]+) % of a core, pacer thread ([\d.]+) %\); (.*)")
_STAT_KEYS = ("rig_steps", "misses", "late_p50_ms", "late_p99_ms", "late_max_ms", "write_p50_ms",
              "write_p99_ms", "write_max_ms", "wjit_p50_ms", "wjit_p99_ms", "wjit_max_ms", "cpu_s", "wall_s",
              "cpu_pct", "pacer_cpu_pct")

# The floor's writer: a SAMPLE every 2 ms at absolute deadlines, reached by a spin (SCHED_FIFO if
# permitted), nothing else in the loop.  argv: seconds, timing-log path.
_FLOOR_WRITER = r"""
import os, sys, time, tty
from actuator import protocol as p
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
except OSError:
    pass
m, s = os.openpty(); tty.setraw(s)
print("f1", os.ttyname(s), flush=True)
secs, log = float(sys.argv[1]), sys.argv[2]
enc = p.FrameEncoder(); t0 = time.monotonic() + 0.3; rows = []
for k in range(int(secs * 500)):
    d = t0 + k * 0.002
    left = d - time.monotonic() - 300e-6
    if left > 0:
        time.sleep(left)
    while time.monotonic() < d:
        pass
    t_us = k * 2000
    try:
        os.write(m, enc.encode(p.Sample(t_us=t_us, ldc_code=12345, pressure_mpa=0.1)))
    except OSError:
        pass
    rows.append(f"f1,{t_us},{d:.7f},{time.monotonic():.7f}\n")
with open(log, "w") as fh:
    fh.write("rig,t_us,deadline_s,written_s\n"); fh.writelines(rows)
"""


def _pcts(a) -> tuple[float, float, float]:
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return (float("nan"),) * 3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


def run_rigs(n_rigs: int, seconds: float, spin_us: float | None = None, priority: int | None = None,
             floor: bool = False, host_priority: int = 0) -> dict:
    load0, cpu0 = os.getloadavg()[0], cpu_times()
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "rigs.json"
        log = Path(d) / "timing.csv"
        cfg.write_text(json.dumps({"rigs": [{"id": f"a{i + 1}", "fixture": "isometric", "seed": i}
                                            for i in range(n_rigs)],
                                   "crosstalk": {"matrix": [[0.0 if i == j else 0.01 for j in range(n_rigs)]
                                                            for i in range(n_rigs)]}}))
        if floor:
            cmd = [sys.executable, "-c", _FLOOR_WRITER, str(seconds + 1.0), str(log)]
        else:
            cmd = [PTCA, "sim", "rig", str(cfg), "--stats", "--duration", str(seconds + 1.5),
                   "--timing-log", str(log)]
            if spin_us is not None:
                cmd += ["--spin-us", str(spin_us)]
            if priority is not None:
                cmd += ["--realtime-priority", str(priority)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, PYTHONUNBUFFERED="1",
                                         PYTHONPATH=str(Path(__file__).resolve().parents[1])))
        ids_paths = [proc.stdout.readline().split() for _ in range(n_rigs)]
        stop = threading.Event()
        host = _Host([pth for _, pth in ids_paths], stop, host_priority)
        host.start()
        time.sleep(seconds + 0.5)  # the measurement window itself (not synchronisation)
        stop.set()
        host.join(2.0)
        readers = host.ports
        _, err = proc.communicate(timeout=30)
        written = {}
        if log.exists():
            for line in log.read_text().splitlines()[1:]:
                rid, t_us, _, w = line.split(",")
                written[(rid, int(t_us))] = float(w)
    out: dict = {"load": max(load0, os.getloadavg()[0]), **machine_share(cpu0, cpu_times()), "host_sched": host.sched}
    m = _STATS.search(err)
    if m:
        out.update({k: (int(v) if k in ("rig_steps", "misses") else float(v))
                    for k, v in zip(_STAT_KEYS, m.groups(), strict=False)})
        out["sched"] = m.group(16).strip()
    elif not floor:
        out["stderr"] = err
    jit, lat, wjit = [], [], []
    gaps = 0
    for (rid, _), r in zip(ids_paths, readers, strict=True):
        a = np.asarray(r.arrivals[100:], dtype=np.int64)  # skip the start-up
        tu = np.asarray(r.t_us[100:], dtype=np.int64)
        if a.size > 2:
            jit.append(np.abs(np.diff(a) / 1e6 - 2.0))
            gaps += int(np.sum(np.diff(tu) != 2000))
            w = np.array([written.get((rid, int(t)), np.nan) for t in tu])
            ok = np.isfinite(w)
            lat.append(a[ok] / 1e9 - w[ok])
            wj = np.abs(np.diff(w) - 0.002)
            wjit.append(wj[np.isfinite(wj)])
    j = np.concatenate(jit) if jit else np.zeros(0)
    hl = np.concatenate(lat) if lat else np.zeros(0)
    wj = np.concatenate(wjit) if wjit else np.zeros(0)
    out.update(zip(("host_jitter_p50_ms", "host_jitter_p99_ms", "host_jitter_max_ms"), _pcts(j), strict=True))
    out.update(zip(("host_lat_p50_ms", "host_lat_p99_ms", "host_lat_max_ms"), _pcts(hl * 1e3), strict=True))
    out.update(zip(("rxwjit_p50_ms", "rxwjit_p99_ms", "rxwjit_max_ms"), _pcts(wj * 1e3), strict=True))
    out.update(samples=int(sum(len(r.arrivals) for r in readers)), t_us_gaps=gaps,
               watchdog_trips=sum(r.tripped for r in readers))
    return out


_ROWS = (("load", "load average (1 min, worst of start/end)"),
         ("busy_pct", "machine busy (% of both cores, others included)"),
         ("steal_pct", "machine steal (% taken by the hypervisor)"),
         ("sched", "rig pacer scheduling"), ("host_sched", "host thread scheduling"),
         ("late_p50_ms", "rig: step lateness p50 (ms)"), ("late_p99_ms", "rig: step lateness p99 (ms)"),
         ("write_p50_ms", "rig: write lateness p50 (ms, last frame of a step)"),
         ("write_p99_ms", "rig: write lateness p99 (ms)"), ("write_max_ms", "rig: write lateness max (ms)"),
         ("wjit_p50_ms", "rig: write jitter |dt-2ms| p50 (ms)"), ("wjit_p99_ms", "rig: write jitter p99 (ms)"),
         ("wjit_max_ms", "rig: write jitter max (ms)"),
         ("rxwjit_p99_ms", "rig: write jitter p99, frames the host got (ms)"),
         ("misses", "rig: deadline misses (> 1 period)"), ("rig_steps", "rig: steps"),
         ("cpu_pct", "rig process CPU (% of one core)"), ("pacer_cpu_pct", "rig pacer thread CPU (%)"),
         ("host_jitter_p50_ms", "host: inter-arrival |dt-2ms| p50 (ms)"),
         ("host_jitter_p99_ms", "host: inter-arrival |dt-2ms| p99 (ms)"),
         ("host_jitter_max_ms", "host: inter-arrival |dt-2ms| max (ms)"),
         ("host_lat_p50_ms", "host: wake-up latency after write p50 (ms)"),
         ("host_lat_p99_ms", "host: wake-up latency p99 (ms)"), ("host_lat_max_ms", "host: wake-up latency max (ms)"),
         ("samples", "host: samples received (all ports)"), ("t_us_gaps", "host: rig-time gaps in samples"),
         ("watchdog_trips", "host: samples with WATCHDOG_TRIPPED"))


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:12.3f}"
    s = "?" if v is None else str(v).replace("SCHED_", "")
    return f"{s[:12]:>12s}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated/measured seconds per test")
    ap.add_argument("--repeat", type=int, default=1, help="real-time runs per column (default 1)")
    ap.add_argument("--spin-us", type=float, default=None, help="ptca sim rig --spin-us (default: its own)")
    ap.add_argument("--realtime-priority", type=int, default=None,
                    help="ptca sim rig --realtime-priority (default: its own; 0 = normal scheduling)")
    ap.add_argument("--host-realtime-priority", type=int, default=0, metavar="N",
                    help="run the bench's host thread SCHED_FIFO N if permitted (default 0: normally, as "
                    "an actuator process runs)")
    ap.add_argument("--floor", action="store_true", help="also measure the host against a bare writer")
    ap.add_argument("--no-speed", action="store_true", help="skip the faster-than-real-time figures")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"# bench_sim  (cores {os.cpu_count()}, load average {load:.2f})")
    if not args.no_speed:
        phys = speed_physics(args.seconds * 5)
        proto = speed_protocol(args.seconds * 5)
        print(f"{'sim speed, 1 rig @500 Hz, physics+sensors':52s} {phys:8.1f} x real time   (target >= 50)")
        print(f"{'sim speed, 1 rig @500 Hz, + protocol frames':52s} {proto:8.1f} x real time")
    cols: list[tuple[str, dict]] = []
    hp = args.host_realtime_priority
    for k in range(args.repeat):
        tag = f" #{k + 1}" if args.repeat > 1 else ""
        if args.floor:
            cols.append((f"floor{tag}", run_rigs(1, args.seconds, floor=True, host_priority=hp)))
        cols.append((f"1 rig{tag}", run_rigs(1, args.seconds, args.spin_us, args.realtime_priority, host_priority=hp)))
        cols.append((f"8 rigs{tag}", run_rigs(8, args.seconds, args.spin_us, args.realtime_priority, host_priority=hp)))
    print(f"{'':52s} " + " ".join(f"{name:>12s}" for name, _ in cols))
    for key, label in _ROWS:
        print(f"{label:52s} " + " ".join(_cell(c.get(key)) for _, c in cols))
    for name, c in cols:
        if "stderr" in c:
            print(f"{name}: could not parse the rig's stats: {c['stderr'].strip()[-300:]}")


if __name__ == "__main__":
    main()
