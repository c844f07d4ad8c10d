"""Helpers of the deployment tests (tests/test_deploy*.py): small wire-level Zenoh processes.

Run as a script, it is a stand-in process that opens a Zenoh session from a JSON5 file (with
``--set KEY:JSON5`` overrides, e.g. to point a deploy/ example file at a test port) and either
subscribes to a key and prints what arrives, or publishes a counter.  Every line it prints is one
event, flushed:

    opened <zid>            the session is open (or ``open-failed <reason>``, exit 3)
    ready                   the subscriber is declared
    got <key> <payload>     one sample (payloads are ``<tag> <seq> <time.time_ns()>``)
    sent <seq> <t_ns>       one put (publisher), after it was handed to Zenoh

Imported (by the tests), it offers :class:`Proc` to run such processes, ptca's router among them,
and wait for their lines with deadlines.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_VENV_PY = REPO / ".venv" / "bin" / "python"
PY = str(_VENV_PY) if _VENV_PY.exists() else sys.executable
PTCA = str(Path(PY).with_name("ptca"))
TOOL = str(Path(__file__).resolve())


class Proc:
    """A child process whose stdout lines are collected by a thread; waits poll with deadlines."""

    def __init__(self, argv: list[str], *, name: str, env: dict | None = None, prefix: list[str] = ()):
        self.name = name
        self.argv = [*prefix, *argv]
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        self.p = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  bufsize=1, cwd=str(REPO), env={**os.environ, **(env or {})},
                                  start_new_session=True)
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            self._q.put(line)

    def wait_line(self, predicate, timeout: float) -> str:
        """The first line (already seen or new) for which ``predicate(line)`` holds, or AssertionError."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            for line in self.lines[seen:]:
                seen += 1
                if predicate(line):
                    return line
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"{self.name}: no matching line within {timeout:.1f} s; "
                                     f"exit={self.p.poll()} output:\n" + "\n".join(self.lines[-40:]))
            try:
                self._q.get(timeout=min(left, 0.05))
            except queue.Empty:
                pass

    def wait_exit(self, timeout: float) -> int:
        return self.p.wait(timeout=timeout)

    def kill9(self) -> None:
        """SIGKILL the process itself (as a crash would)."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGKILL)
        self.p.wait(timeout=10)

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM, then SIGKILL of this child's own process group if it does not exit in time."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(timeout=10)


def got_lines(proc: Proc, key: str | None = None, tag: str | None = None) -> list[str]:
    """The ``got`` lines of a subscriber process, optionally only of one key and one payload tag."""
    out = []
    for line in list(proc.lines):
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "got" and (key is None or parts[1] == key) \
                and (tag is None or parts[2] == tag):
            out.append(line)
    return out


def got_payloads(proc: Proc, key: str | None = None, tag: str | None = None) -> list[tuple[int, int]]:
    """(seq, t_ns) of the ``got`` lines of a subscriber process (payloads ``<tag> <seq> <t_ns>``)."""
    return [(int(line.split()[3]), int(line.split()[4])) for line in got_lines(proc, key, tag)]


def sent_times(proc: Proc) -> list[int]:
    """t_ns of each ``sent`` line of a publisher process."""
    return [int(line.split()[2]) for line in list(proc.lines) if line.startswith("sent ")]


def tool(mode: str, config: Path | str, key: str, *sets: str, tag: str = "x", every_s: float = 0.02,
         name: str | None = None, prefix: list[str] = ()) -> Proc:
    """Start this file as a stand-in process (``sub`` or ``pub``)."""
    argv = [PY, TOOL, mode, str(config), key, "--tag", tag, "--every", str(every_s)]
    for s in sets:
        argv += ["--set", s]
    return Proc(argv, name=name or f"{mode}:{tag}", prefix=prefix)


def router(config: Path | str | None, *args: str, name: str = "router", prefix: list[str] = ()) -> Proc:
    """Start ``ptca router`` (the real command) with optional extra arguments."""
    argv = [PTCA, "router", *([] if config is None else ["--zenoh-config", str(config)]), *args]
    return Proc(argv, name=name, prefix=prefix)


def have_openssl() -> bool:
    return shutil.which("openssl") is not None


# --------------------------------------------------------------------------------- stand-in process
def _main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("mode", choices=("sub", "pub"))
    ap.add_argument("config")
    ap.add_argument("key")
    ap.add_argument("--set", action="append", default=[], metavar="KEY:JSON5")
    ap.add_argument("--tag", default="x")
    ap.add_argument("--every", type=float, default=0.02, help="publisher period (s)")
    args = ap.parse_args(argv)

    import zenoh

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    conf = zenoh.Config.from_file(args.config)
    for item in args.set:
        k, _, v = item.partition(":")
        conf.insert_json5(k, v)
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        print("open-failed", str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__,
              flush=True)
        return 3
    print("opened", session.zid(), flush=True)
    try:
        if args.mode == "sub":
            sub = session.declare_subscriber(args.key)  # default FIFO channel: polled, no callback work
            print("ready", flush=True)
            while not stop.is_set():
                s = sub.try_recv()
                if s is None:
                    stop.wait(0.005)
                    continue
                print("got", s.key_expr, s.payload.to_string(), flush=True)
        else:
            pub = session.declare_publisher(args.key)
            seq = 0
            while not stop.is_set():
                pub.put(f"{args.tag} {seq} {time.time_ns()}")
                print("sent", seq, time.time_ns(), flush=True)
                seq += 1
                stop.wait(args.every)
    finally:
        session.close()
    return 0


def client_sets(endpoint: str, *, user: str | None = None, password: str | None = None,
                anonymous: bool = False, timeout_ms: int | None = 5000) -> list[str]:
    """``--set`` overrides that point a deploy/ client file at a test router (and change its user;
    ``anonymous``: no credentials at all)."""
    sets = [f"connect/endpoints:{json.dumps([endpoint])}"]
    if timeout_ms is not None:
        sets.append(f"connect/timeout_ms:{timeout_ms}")
    if anonymous or user is not None or password is not None:
        sets.append(f"transport/auth/usrpwd:{json.dumps({'user': user, 'password': password})}")
    return sets


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
