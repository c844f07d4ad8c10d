"""The supervisor restarts crashed children with back-off, logs them, and stops them in order."""

from __future__ import annotations

import sys
import threading
import time

from ptca.supervisor import ChildSpec, Supervisor


def _wait(pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_restart_with_backoff_and_logs(tmp_path):
    sup = Supervisor(tmp_path / "logs", backoff_initial_s=0.05, backoff_max_s=0.2)
    seen = []
    sup.add(ChildSpec("crasher", (sys.executable, "-c", "print('hello from child'); raise SystemExit(3)"),
                      on_line=seen.append))
    assert _wait(lambda: (sup.poll() or True) and sup.children["crasher"].restarts >= 3)
    c = sup.children["crasher"]
    assert c.exits[:3] == [3, 3, 3]
    assert c.backoff_s <= 0.2  # capped
    sup.shutdown()
    assert _wait(lambda: (tmp_path / "logs" / "crasher.log").read_text().count("hello from child") >= 3)
    assert "hello from child" in seen


def test_shutdown_terminates_in_reverse_order(tmp_path):
    out = tmp_path / "order.txt"
    code = ("import signal,sys,time\n"
            "def h(*a):\n open(sys.argv[2],'a').write(sys.argv[1]+'\\n'); sys.exit(0)\n"
            "signal.signal(signal.SIGTERM,h)\nprint('ready',flush=True)\n"
            "while True: time.sleep(0.05)\n")
    sup = Supervisor(tmp_path / "logs")
    ready = threading.Event()
    n_ready = []

    def on_line(line):
        if line == "ready":
            n_ready.append(1)
            if len(n_ready) == 2:
                ready.set()

    sup.add(ChildSpec("first", (sys.executable, "-c", code, "first", str(out)), on_line=on_line))
    sup.add(ChildSpec("second", (sys.executable, "-c", code, "second", str(out)), on_line=on_line))
    assert ready.wait(10)
    sup.shutdown()
    assert out.read_text().split() == ["second", "first"]
    assert not any(c.running for c in sup.children.values())


def test_child_cpu_affinity_holds_for_its_threads_and_its_children(tmp_path):
    # ChildSpec.cpus pins the child; threads it starts and processes it spawns inherit the pinning
    # (what `ptca up --sim-cpus` relies on for the simulated robot's statics workers).
    import os

    import pytest

    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        pytest.skip("needs two CPUs to tell a pinned child from an unpinned one")
    cpu = allowed[-1]
    code = ("import os, subprocess, sys, threading\n"
            "seen = []\n"
            "t = threading.Thread(target=lambda: seen.append(sorted(os.sched_getaffinity(0)))); t.start(); t.join()\n"
            "kid = subprocess.run([sys.executable, '-c', 'import os; print(sorted(os.sched_getaffinity(0)))'],"
            " capture_output=True, text=True).stdout.strip()\n"
            "print('main', sorted(os.sched_getaffinity(0)), 'thread', seen[0], 'child', kid, flush=True)\n")
    lines = []
    sup = Supervisor(tmp_path / "logs")
    sup.add(ChildSpec("pinned", (sys.executable, "-c", code), restart=False, cpus=frozenset({cpu}),
                      on_line=lines.append))
    sup.add(ChildSpec("free", (sys.executable, "-c", code), restart=False, on_line=lines.append))
    assert _wait(lambda: len([ln for ln in lines if ln.startswith("main")]) == 2, timeout=30)
    sup.shutdown()
    pinned = f"main [{cpu}] thread [{cpu}] child [{cpu}]"
    assert any(ln.strip() == pinned for ln in lines), lines
    assert any(ln.strip() == f"main {allowed} thread {allowed} child {allowed}" for ln in lines), lines


def test_sim_cpus_lists_are_parsed_and_checked():
    import os

    import pytest

    from actuator.errors import PtcaError
    from ptca.system import parse_cpus

    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) >= 2:
        assert parse_cpus(str(allowed[-1])) == {allowed[-1]}
        assert parse_cpus(f"{allowed[0]}-{allowed[0]}") == {allowed[0]}
    for bad, msg in [("x", "not a CPU list"), ("3-1", "not a CPU list"), ("", "not a CPU list"),
                     ("4096", "not available"), (",".join(map(str, allowed)), "no CPU left")]:
        with pytest.raises(PtcaError, match=msg):
            parse_cpus(bad)
