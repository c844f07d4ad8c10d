"""Real-time scheduling for the threads that keep time: a rig's pacer, an actuator's control loop.

Linux only, best effort: SCHED_FIFO when the process may (root, CAP_SYS_NICE or RLIMIT_RTPRIO), else a
lower nice value for the thread, else nothing.  A SCHED_FIFO thread preempts every normal thread the
moment it becomes runnable, which is what a loop that sleeps until its next sample or deadline needs on
a busy machine; the kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, by default
950 ms per second) still leaves the rest of the machine 5 % if such a thread ever spun.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

__all__ = ["enter_realtime"]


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
