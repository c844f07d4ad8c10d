"""One Table I row through the real processes (``ptca sim rig`` + ``ptca actuator`` over Zenoh)."""

from __future__ import annotations

__all__ = ["run_process_row"]


def run_process_row(s, params, table1: dict, out, progress) -> dict:
    """Not available yet: the actuator process is not committed (see the report)."""
    return {"ok": False, "note": "the actuator process path is not wired into ptca reproduce yet"}
