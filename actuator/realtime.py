"""Real-time scheduling for the threads that keep time: a rig's pacer, an actuator's control loop.

Also the garbage collector's share of a loop's stalls: a full (generation-2) collection traverses every
container object of the process — ~70 000 after importing numpy, scipy and zenoh, 34 ms on this machine
when its caches are warm, 60–110 ms under load — and every thread waits for it behind the GIL.  Loops
call :func:`freeze_heap` once they are set up, so later full collections traverse only what the loop
itself made since; :class:`GcPauses` measures what collections still cost (the node reports it).

Linux only, best effort: SCHED_FIFO when the process may (root, CAP_SYS_NICE or RLIMIT_RTPRIO), else a
lower nice value for the thread, else nothing.  A SCHED_FIFO thread preempts every normal thread the
moment it becomes runnable, which is what a loop that sleeps until its next sample or deadline needs on
a busy machine; the kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, by default
950 ms per second) still leaves the rest of the machine 5 % if such a thread ever spun.
"""

from __future__ import annotations

import gc
import os
import threading
import time
from collections.abc import Callable

__all__ = ["GcPauses", "cpu_times", "enter_realtime", "freeze_heap", "machine_share"]


def cpu_times() -> list[int]:
    """The machine's CPU time counters from /proc/stat (user nice system idle iowait irq softirq
    steal, in clock ticks); zeros where there is no /proc/stat."""
    try:
        with open("/proc/stat") as fh:
            return [int(v) for v in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return [0] * 8


def machine_share(before: list[int], after: list[int]) -> dict[str, float]:
    """Busy, idle and steal (time the hypervisor gave the vCPUs to someone else) between two
    :func:`cpu_times` readings, as % of all CPU time of the machine."""
    d = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(d)
    if total <= 0:  # no tick between the readings (or no /proc/stat)
        return {"busy_pct": 0.0, "idle_pct": 0.0, "steal_pct": 0.0}
    return {"busy_pct": 100.0 * (total - d[3] - d[4] - d[7]) / total, "idle_pct": 100.0 * d[3] / total,
            "steal_pct": 100.0 * d[7] / total}


def freeze_heap() -> int:
    """Collect once, then move every object alive into the collector's permanent generation.

    Call it when a long-running loop has finished its set-up (imports, models, sessions): frozen
    objects are never traversed again, so a later full collection costs what the loop allocated
    since, not the interpreter's whole import graph.  Returns the number of frozen objects.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcPauses:
    """Duration of the cyclic collector's pauses, per generation (``gc.callbacks``; ~1 µs each).

    ``max_ms[g]`` is the longest pause of generation ``g`` so far, ``counts[g]`` how many ran.
    """

    def __init__(self) -> None:
        self.counts = [0, 0, 0]
        self.max_ms = [0.0, 0.0, 0.0]
        self._t0 = 0.0
        gc.callbacks.append(self._callback)

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        g = info.get("generation", 2)
        ms = (time.perf_counter() - self._t0) * 1e3
        self.counts[g] += 1
        if ms > self.max_ms[g]:
            self.max_ms[g] = ms

    def info(self) -> dict:
        return {"collections": list(self.counts), "max_pause_ms": [round(m, 3) for m in self.max_ms]}

    def close(self) -> None:
        try:
            gc.callbacks.remove(self._callback)
        except ValueError:
            pass


def enter_realtime(priority: int) -> tuple[str, Callable[[], None]]:
    """Ask for SCHED_FIFO ``priority`` for the calling thread, else nice −10, else nothing.

    Returns (what was obtained, a function restoring the thread's previous scheduling).  Never raises:
    without CAP_SYS_NICE (or RLIMIT_RTPRIO / RLIMIT_NICE) the thread simply keeps SCHED_OTHER.
    """
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "SCHED_OTHER", lambda: None
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
        prio = min(int(priority), os.sched_get_priority_max(os.SCHED_FIFO))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))

        def restore_fifo() -> None:
            try:
                os.sched_setscheduler(0, old_policy, old_param)
            except OSError:
                pass

        return f"SCHED_FIFO {prio}", restore_fifo
    except (OSError, AttributeError):
        pass
    tid = threading.get_native_id()  # setpriority on a tid changes that thread only (Linux)
    try:
        old_nice = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, max(-20, old_nice - 10))

        def restore_nice() -> None:
            try:
                os.setpriority(os.PRIO_PROCESS, tid, old_nice)
            except OSError:
                pass

        return f"nice {os.getpriority(os.PRIO_PROCESS, tid)}", restore_nice
    except (OSError, AttributeError):
        return "SCHED_OTHER (real-time priority not permitted)", lambda: None
