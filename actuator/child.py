"""Child processes whose output lines are collected by a thread: start, wait for a line, stop as a group.

One implementation for everything in ptca that runs other ``ptca`` processes and reads what they print —
the supervisor's stop, the fault harness, the reproduction's process rows, the tests.  Each child gets a
session of its own (``start_new_session``), so a signal reaches its whole process group; its stdout and
stderr are merged and read line by line by a daemon thread (a full pipe never blocks the child), and kept
in ``lines`` (optionally also written to a log file).  Stdlib only.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

__all__ = ["Child", "ChildExited", "stop_group"]


class ChildExited(RuntimeError):
    """The child ended before printing the line waited for."""


def stop_group(proc: subprocess.Popen, timeout_s: float) -> bool:
    """SIGTERM ``proc``'s process group, wait up to ``timeout_s``, then SIGKILL it; True if it was killed."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    try:
        proc.wait(timeout_s)
        return False
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(5)
        return True


class Child:
    """``argv`` started in a session of its own; its output lines in ``lines`` (and ``log``, if given)."""

    def __init__(self, argv: list[str], *, env: dict[str, str] | None = None, cwd: str | None = None,
                 log: Path | None = None, log_mode: str = "a", stdin_pipe: bool = False) -> None:
        self.argv = argv
        self.log = log
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
                                  env=env, cwd=cwd, start_new_session=True)
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        self._eof = threading.Event()  # the pump has read everything the child wrote
        self._t = threading.Thread(target=self._pump, args=(log_mode,), daemon=True)
        self._t.start()

    def _pump(self, log_mode: str) -> None:
        fh = open(self.log, log_mode) if self.log else None  # noqa: SIM115 - closed below, thread-owned
        try:
            for raw in iter(self.p.stdout.readline, b""):
                line = raw.decode(errors="replace").rstrip("\n")
                self.lines.append(line)
                self._q.put(line)
                if fh:
                    fh.write(line + "\n")
                    fh.flush()
        finally:
            if fh:
                fh.close()
            self._eof.set()
            self._q.put(None)

    def next_match(self, pattern: str, timeout_s: float) -> re.Match:
        """The first line not yet consumed by this method that matches ``pattern`` (regex).

        Raises :class:`ChildExited` if the child's output ends first, :class:`TimeoutError` at the deadline.
        """
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                self._q.put(None)  # keep the end mark for a later call
                raise ChildExited(f"exited ({self.p.wait()}) before a line matching {pattern!r}")
            if m := rx.search(line):
                return m
        raise TimeoutError(f"no line matching {pattern!r} within {timeout_s:g} s")

    def send_line(self, line: str) -> None:
        """Write one line to the child's stdin (``stdin_pipe=True``)."""
        self.p.stdin.write(line.encode() + b"\n")
        self.p.stdin.flush()

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.p.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM the group, SIGKILL after ``timeout_s``; the exit status."""
        if self.p.poll() is None:
            stop_group(self.p, timeout_s)
        self._t.join(5)
        return self.p.returncode

    def output(self) -> str:
        return "\n".join(self.lines)
