"""One Table I row through the real processes (``ptca sim rig`` + ``ptca actuator`` over Zenoh).

Not implemented yet: every row currently runs in-process (:mod:`.experiments`).  The plan: save the
calibrated parameter file, start ``ptca sim rig`` (isometric rig, ``--truth-dir``) and
``ptca actuator --params … --record …`` on a Zenoh config connecting to this process's listener,
send one TRAJECTORY command (FORCE, SELF_SENSING, sine 0.2 Hz), and score the true force of the
truth CSV against the setpoint column of the actuator's recording, joined on rig time.
"""

from __future__ import annotations

__all__ = ["run_process_row"]


def run_process_row(s, params, table1: dict, out, progress) -> dict:
    """Returns ``{"ok": False, "note": why}`` until the process path is implemented."""
    return {"ok": False, "note": "not implemented in this version of `ptca reproduce` (the actuator "
            "process exists; every Table I row ran in-process)."}
