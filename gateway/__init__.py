"""The browser dashboard: a viser app that watches and steers one robot over Zenoh only.

Names are imported lazily so that ``ptca --help`` does not pull in viser.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["GatewayConfig", "RobotHints", "read_robot_hints", "LatestStore", "Gateway", "main"]

_WHERE = {
    "GatewayConfig": "gateway.config",
    "RobotHints": "gateway.config",
    "read_robot_hints": "gateway.config",
    "LatestStore": "gateway.state",
    "Gateway": "gateway.app",
    "main": "gateway.app",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'gateway' has no attribute {name!r}")
