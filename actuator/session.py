"""Zenoh sessions: Zenoh's own JSON5 config files, or a built-in loopback default.

Deployments (routers, TLS, access control) are configured with Zenoh's own JSON5 files, passed as
``--zenoh-config FILE`` to every ptca process (see docs/deploy.md).  Without a file ptca uses a
loopback-only peer default that needs no router and no multicast:

* multicast scouting off, gossip scouting on, everything bound to 127.0.0.1;
* the first process listens on ``tcp/127.0.0.1:7447`` (Zenoh's standard port); later processes find
  that port taken, listen on an ephemeral loopback port and connect to 7447; gossip then gives every
  peer the others' endpoints, so the mesh survives the first process exiting.  A Zenoh router
  already running on 127.0.0.1:7447 is joined the same way.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from actuator.errors import PtcaError

__all__ = ["DEFAULT_PORT", "loopback_config", "load_config", "open_session"]

DEFAULT_PORT = 7447


def loopback_config(*, listen: list[str] | None = None, connect: list[str] | None = None,
                    mode: str = "peer") -> zenoh.Config:
    """A Zenoh config restricted to explicit endpoints: no multicast, loopback only."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "true")
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    return conf


def load_config(path: str | Path) -> zenoh.Config:
    """Read one of Zenoh's JSON5 config files; a clear one-line error if it is missing or invalid."""
    p = Path(path)
    if not p.is_file():
        raise PtcaError(f"{p}: Zenoh config file not found")
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh raises ZError with a long message; keep its first line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PtcaError(f"{p}: invalid Zenoh config: {first}") from None


def open_session(config_path: str | Path | None = None, *, port: int = DEFAULT_PORT) -> zenoh.Session:
    """Open a session from a JSON5 file, or the loopback default described in the module docstring."""
    if config_path is not None:
        conf = load_config(config_path)
        try:
            return zenoh.open(conf)
        except Exception as exc:
            raise PtcaError(f"{config_path}: cannot open Zenoh session: {str(exc).splitlines()[0]}") from None
    hub = f"tcp/127.0.0.1:{port}"
    try:
        return zenoh.open(loopback_config(listen=[hub]))
    except Exception:
        # The port is taken (another ptca process, or a router): join it.
        return zenoh.open(loopback_config(listen=["tcp/127.0.0.1:0"], connect=[hub]))
