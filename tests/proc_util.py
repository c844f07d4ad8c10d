"""Helpers for tests that run real ``ptca`` processes: start, read lines with a deadline, stop."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

PTCA = str(Path(sys.executable).with_name("ptca"))


class Proc:
    """A child process whose output lines are collected by a thread (never blocks the test)."""

    def __init__(self, argv: list[str], *, env: dict[str, str] | None = None, cwd: str | None = None) -> None:
        full_env = dict(os.environ, PYTHONUNBUFFERED="1")
        full_env.update(env or {})
        self.argv = argv
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL,
                                  env=full_env, cwd=cwd, start_new_session=True)
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self) -> None:
        for raw in iter(self.p.stdout.readline, b""):
            line = raw.decode(errors="replace").rstrip("\n")
            self.lines.append(line)
            self._q.put(line)
        self._q.put(None)

    def wait_line(self, pattern: str, timeout: float = 20.0) -> re.Match:
        """The first not-yet-consumed line matching ``pattern`` (regex), or AssertionError at the deadline."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no line matching {pattern!r} within {timeout} s from {self.argv}:\n"
                                     + "\n".join(self.lines[-40:]))
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(f"process exited ({self.p.wait()}) before a line matching {pattern!r}:\n"
                                     + "\n".join(self.lines[-40:]))
            m = rx.search(line)
            if m:
                return m

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.p.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout: float = 10.0) -> int:
        if self.p.poll() is None:
            self.signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.p.wait(5)
        return self.p.returncode

    def output(self) -> str:
        return "\n".join(self.lines)


def ptca(*args: str, **kw) -> Proc:
    return Proc([PTCA, *args], **kw)


def poll(pred, timeout: float = 10.0, period: float = 0.01, what: str = "condition"):
    """Poll ``pred()`` until it returns a truthy value; AssertionError at the deadline."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(period)
    raise AssertionError(f"{what} not met within {timeout} s")
