"""Benchmark of the actuator process (issue 4 targets), measured side by side in one run.

* sample → published-state latency: the (simulated) rig writes a SAMPLE frame on its pty → a
  subscriber in another process than the actuator has the decoded state (target p99 ≤ 2 ms at 500 Hz);
* the Zenoh leg alone (node publish → subscriber receive), against a bare zenoh-python publisher →
  subscriber pair in separate processes with the same payload size, in the same run (target ≤ 1.5×);
* CPU of the actuator process at 500 Hz (target ≤ 5 % of one core), from /proc/<pid>/stat.

The rig runs in this process (sim.rig on a real pty, paced to wall time) so the write time of every
frame is known; `ptca actuator` and the bare publisher are separate processes.

    .venv/bin/python bench/bench_actuator.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from actuator import wire  # noqa: E402
from actuator.session import load_config  # noqa: E402
from sim.plant import RigConfig  # noqa: E402
from sim.rig import Pacer, RigBench  # noqa: E402
from tests.proc_util import Proc, ptca  # noqa: E402
from tests.zenoh_util import hub_and_spoke  # noqa: E402

BARE = textwrap.dedent("""
    import sys, time, zenoh
    from actuator.session import load_config
    s = zenoh.open(load_config(sys.argv[1]))
    pub = s.declare_publisher("bench/bare", congestion_control=zenoh.CongestionControl.DROP)
    size, rate, secs = int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
    print("ready", flush=True)
    t0 = time.monotonic(); n = 0
    while time.monotonic() - t0 < secs:
        n += 1
        nxt = t0 + n / rate
        while time.monotonic() < nxt:
            pass
        pub.put(time.time_ns().to_bytes(8, "little") + bytes(size - 8))
    s.close()
""")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(a, q):
    return float(np.percentile(np.asarray(a), q)) if len(a) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="ptca-bench-act-"))
    hub, spokes = hub_and_spoke(tmp, 3)
    session = zenoh.open(load_config(hub))
    bench = RigBench([RigConfig(id="a1", fixture="isometric", length_mm=140.0, seed=1, sample_rate_hz=500)])
    rig = bench.rig("a1")
    write_ns: dict[int, int] = {}
    # Wall time of each sample, keyed by its rig timestamp: the rig's per-reading callback runs just
    # before the SAMPLE frame is encoded and written (so the figure slightly over-states the latency).
    rig.on_reading.append(lambda r: write_ns.__setitem__(rig.t_us, time.time_ns()))
    path = rig.open_pty()
    pacer = Pacer([bench]).start()
    act = ptca("actuator", "--port", path, "--id", "a1", "--params", str(ROOT / "examples/params/a1.json"),
               "--robot", "bench", "--zenoh-config", str(spokes[0]), "--command-timeout", "0")
    sub = session.declare_subscriber(wire.Keys("bench").state("a1"), zenoh.handlers.FifoChannel(1 << 16))
    print(f"actuator process pid {act.p.pid}; warming up …", file=sys.stderr)
    deadline = time.monotonic() + 30
    while sub.try_recv() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(2.0)  # let start-up transients (imports, filter design) pass before measuring
    while sub.try_recv() is not None:
        pass
    write_ns.clear()
    t_cpu0, t0 = cpu_s(act.p.pid), time.monotonic()
    lat_total, lat_zenoh = [], []
    end = t0 + args.seconds
    while time.monotonic() < end:
        s = sub.recv()  # blocking: a spin on try_recv() would starve the in-process rig's pacer thread
        now = time.time_ns()
        st = wire.decode(s.payload.to_bytes())
        lat_zenoh.append((now - st.t_pub_ns) / 1e3)
        t_us = int(round(st.t_rig_s * 1e6)) & 0xFFFFFFFF
        w = write_ns.pop(t_us, None)
        if w is not None:
            lat_total.append((now - w) / 1e3)
    elapsed = time.monotonic() - t0
    cpu = (cpu_s(act.p.pid) - t_cpu0) / elapsed * 100
    n_states = len(lat_zenoh)
    act.stop()
    pacer.stop()
    rig.close()

    # Bare pair, same payload size, same rate, separate publisher process.
    size = len(wire.encode(st))
    bare_sub = session.declare_subscriber("bench/bare", zenoh.handlers.FifoChannel(1 << 16))
    pub = Proc([sys.executable, "-c", BARE, str(spokes[1]), str(size), "500", str(args.seconds + 1)],
               env={"PYTHONPATH": str(ROOT)})
    pub.wait_line("ready")
    lat_bare = []
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        s = bare_sub.recv()
        lat_bare.append((time.time_ns() - int.from_bytes(s.payload.to_bytes()[:8], "little")) / 1e3)
    pub.stop()
    session.close()
    load = os.getloadavg()[0]
    print(f"actuator process at 500 Hz, {args.seconds:.0f} s, load average {load:.1f} on {os.cpu_count()} CPUs")
    print(f"  states received: {n_states} ({n_states / elapsed:.0f}/s); matched to rig writes: {len(lat_total)}")
    print(f"  rig write → state in another process: p50 {pct(lat_total, 50):7.0f} µs  p99 {pct(lat_total, 99):7.0f} µs"
          f"   (target p99 ≤ 2000 µs)")
    zn50, zn99, b50, b99 = pct(lat_zenoh, 50), pct(lat_zenoh, 99), pct(lat_bare, 50), pct(lat_bare, 99)
    print(f"  Zenoh leg (node publish → receive): p50 {zn50:7.0f} µs  p99 {zn99:7.0f} µs")
    print(f"  bare zenoh pair, {size} B at 500 Hz: p50 {b50:7.0f} µs  p99 {b99:7.0f} µs  ({len(lat_bare)} msgs)")
    print(f"  ratio node/bare: p50 {zn50 / b50:.2f}×  p99 {zn99 / b99:.2f}×   (target ≤ 1.5×)")
    print(f"  actuator process CPU: {cpu:.1f} % of one core   (target ≤ 5 %)")


if __name__ == "__main__":
    main()
