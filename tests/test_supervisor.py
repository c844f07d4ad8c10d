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
