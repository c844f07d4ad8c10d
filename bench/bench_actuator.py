"""Benchmark of the actuator process (issue 4 targets), measured side by side in one run.

* sample → published-state latency: the (simulated) rig writes a SAMPLE frame on its pty → a
  subscriber in another process than the actuator has the state (target p99 ≤ 2 ms at 500 Hz);
* the Zenoh leg alone (node publish → subscriber receive), against a bare zenoh-python publisher →
  subscriber pair with the same payload size and rate, in separate processes, running *at the same
  time* as the node (same load, same topology) (target ≤ 1.5×);
* CPU of the actuator process at 500 Hz (target ≤ 5 % of one core), from /proc/<pid>/stat (CPU time
  over wall time; per thread too), with the node in its default configuration plus ``--record``
  (every sample recorded, every sample published) unless told otherwise.

The rig runs in this process (sim.rig on a real pty, paced to wall time) so the write time of every
frame is known; ``ptca actuator`` and the bare publisher are separate processes; this process only
stamps arrivals in its Zenoh callbacks (decoding happens after the run).

    .venv/bin/python bench/bench_actuator.py [--seconds 10] [--publish-every N] [--no-record]
                                             [--profile]   # cProfile inside `ptca actuator`, top entries
"""

from __future__ import annotations

import argparse
import glob
import os
import pstats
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

#: The bare pair's publisher: sleeps to each deadline (as the node sleeps until a frame arrives), then
#: stamps the wall clock into the payload and puts it, like the node stamps t_pub_ns.
BARE = textwrap.dedent("""
    import sys, threading, time, zenoh
    from actuator.session import load_config
    s = zenoh.open(load_config(sys.argv[1]))
    pub = s.declare_publisher("bench/bare", congestion_control=zenoh.CongestionControl.DROP)
    size, rate = int(sys.argv[2]), float(sys.argv[3])
    pad = bytes(size - 8)
    print("ready", flush=True)
    ev = threading.Event()
    t0 = time.monotonic(); n = 0
    while True:
        n += 1
        left = t0 + n / rate - time.monotonic()
        if left > 0:
            ev.wait(left)  # pacing of the publisher (as the rig paces the node)
        pub.put(time.time_ns().to_bytes(8, "little") + pad)
""")


def cpu_s(pid: int, tid: int | None = None) -> float:
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def threads_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name (threads of one name summed)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            if int(task.name) == pid:
                name = "loop (main thread)"
            elif name == "ptca":  # Python threads keep the process's name: serial reader, heartbeat
                name = "other Python threads"
            out[name] = out.get(name, 0.0) + cpu_s(pid, int(task.name))
        except (FileNotFoundError, ProcessLookupError):
            pass
    return out


def pct(a, q):
    return float(np.percentile(np.asarray(a), q)) if len(a) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--publish-every", type=int, default=1, help="the node's --publish-every (default 1)")
    ap.add_argument("--no-record", action="store_true", help="run the node without --record")
    ap.add_argument("--no-bare", action="store_true", help="skip the bare pair (node alone)")
    ap.add_argument("--profile", action="store_true",
                    help="cProfile inside the actuator process (PTCA_PROFILE) and print its top entries")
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

    # Callbacks only stamp and keep the payload (decoded after the run).
    node_rx: list[tuple[int, bytes]] = []
    bare_rx: list[tuple[int, bytes]] = []
    recording = [True]

    def on_node(s) -> None:
        if recording[0]:
            node_rx.append((time.time_ns(), s.payload.to_bytes()))

    def on_bare(s) -> None:
        if recording[0]:
            bare_rx.append((time.time_ns(), s.payload.to_bytes()))

    sub = session.declare_subscriber(wire.Keys("bench").state("a1"), on_node)
    bare_sub = session.declare_subscriber("bench/bare", on_bare)
    argv = ["actuator", "--port", path, "--id", "a1", "--params", str(ROOT / "examples/params/a1.json"),
            "--robot", "bench", "--zenoh-config", str(spokes[0]), "--command-timeout", "0",
            "--publish-every", str(args.publish_every)]
    if not args.no_record:
        argv += ["--record", str(tmp / "a1.csv")]
    env = {"OPENBLAS_NUM_THREADS": "1"}
    if args.profile:
        env["PTCA_PROFILE"] = str(tmp / "prof")
    act = ptca(*argv, env=env)
    # A state payload of the default layout: the bare pair's size.
    size = len(wire.encode(wire.ActuatorState(*([0] * 24))))
    bare = None
    if not args.no_bare:
        bare = Proc([sys.executable, "-c", BARE, str(spokes[1]), str(size), str(500 / args.publish_every)],
                    env={"PYTHONPATH": str(ROOT)})
        bare.wait_line("ready")
    print(f"actuator process pid {act.p.pid}; warming up …", file=sys.stderr)
    # Warm-up: 2 s worth of states (imports, filter design, first Zenoh routes) and the node caught up
    # with the rig (its newest state less than 20 ms behind the rig's write), then measure.
    rate = 500 / args.publish_every

    def caught_up() -> bool:
        if len(node_rx) < 2 * rate or (bare is not None and len(bare_rx) < 2 * rate):
            return False
        now, payload = node_rx[-1]
        w = write_ns.get(int(round(wire.decode(payload).t_rig_s * 1e6)) & 0xFFFFFFFF)
        return w is not None and now - w < 20e6

    deadline = time.monotonic() + 60
    while not caught_up():
        if time.monotonic() > deadline:
            raise SystemExit(f"not caught up: node {len(node_rx)}, bare {len(bare_rx)} states\n" + act.output())
        time.sleep(0.05)  # polling interval
    load0 = os.getloadavg()
    node_rx.clear()
    bare_rx.clear()
    write_ns.clear()
    th0 = threads_cpu(act.p.pid)
    bare_cpu0 = cpu_s(bare.p.pid) if bare is not None else 0.0
    t_cpu0, t0 = cpu_s(act.p.pid), time.monotonic()
    time.sleep(args.seconds)  # the measurement window (callbacks collect meanwhile)
    recording[0] = False
    elapsed = time.monotonic() - t0
    cpu_used = cpu_s(act.p.pid) - t_cpu0
    bare_cpu = (cpu_s(bare.p.pid) - bare_cpu0) if bare is not None else float("nan")
    th1 = threads_cpu(act.p.pid)
    load1 = os.getloadavg()
    writes = dict(write_ns)
    act.stop()
    if bare is not None:
        bare.stop()
    sub.undeclare()
    bare_sub.undeclare()
    pacer.stop()
    rig.close()
    session.close()

    lat_total, lat_zenoh = [], []
    for now, payload in node_rx:
        st = wire.decode(payload)
        lat_zenoh.append((now - st.t_pub_ns) / 1e3)
        w = writes.get(int(round(st.t_rig_s * 1e6)) & 0xFFFFFFFF)
        if w is not None:
            lat_total.append((now - w) / 1e3)
    lat_bare = [(now - int.from_bytes(p[:8], "little")) / 1e3 for now, p in bare_rx]
    n_states = len(node_rx)
    cpu = cpu_used / elapsed * 100
    config = (f"--publish-every {args.publish_every}, " + ("no recording" if args.no_record else "--record")
              + ", IDLE (20 Hz held-pressure ticks), observer on every sample")
    print(f"actuator process at 500 Hz sampling, {args.seconds:.0f} s; {config}")
    print(f"  load average {load0[0]:.2f} at start, {load1[0]:.2f} at end ({os.cpu_count()} CPUs)")
    print(f"  states received: {n_states} ({n_states / elapsed:.0f}/s); matched to rig writes: {len(lat_total)}")
    print(f"  rig write → state in another process: p50 {pct(lat_total, 50):7.0f} µs  p99 {pct(lat_total, 99):7.0f} µs"
          f"  max {pct(lat_total, 100):7.0f} µs   (target p99 ≤ 2000 µs)")
    zn50, zn99, b50, b99 = pct(lat_zenoh, 50), pct(lat_zenoh, 99), pct(lat_bare, 50), pct(lat_bare, 99)
    print(f"  Zenoh leg (node publish → receive): p50 {zn50:7.0f} µs  p99 {zn99:7.0f} µs")
    if bare is not None:
        print(f"  bare zenoh pair, {size} B at {rate:.0f} Hz, same time: p50 {b50:7.0f} µs  p99 {b99:7.0f} µs"
              f"  ({len(lat_bare)} msgs)")
        print(f"  ratio node/bare: p50 {zn50 / b50:.2f}×  p99 {zn99 / b99:.2f}×   (target ≤ 1.5×)")
        print(f"  bare publisher process CPU (sleep, stamp, put; no serial, no maths): "
              f"{bare_cpu / elapsed * 100:.1f} % of one core")
    per = cpu_used / max(n_states * args.publish_every, 1) * 1e6
    print(f"  actuator process CPU: {cpu:.1f} % of one core ({cpu_used:.2f} s CPU in {elapsed:.1f} s; "
          f"{per:.0f} µs per sample)   (target ≤ 5 %)")
    per_thread = sorted(((th1.get(k, 0.0) - th0.get(k, 0.0), k) for k in th1), reverse=True)
    print("  by thread: " + ", ".join(f"{k} {v / elapsed * 100:.1f} %" for v, k in per_thread if v > 0))
    if args.profile:
        for f in sorted(glob.glob(str(tmp / "prof" / "*.prof"))):
            print(f"\n== {Path(f).name}")
            pstats.Stats(f).sort_stats("tottime").print_stats(22)


if __name__ == "__main__":
    main()
