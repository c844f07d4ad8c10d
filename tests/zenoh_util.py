"""Helpers for tests that run real Zenoh sessions on 127.0.0.1 (multicast off, explicit endpoints)."""

from __future__ import annotations

import json
import socket
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(path: Path, *, listen: list[str] | None = None, connect: list[str] | None = None,
                 mode: str = "peer") -> Path:
    """Write a Zenoh JSON5 config file (JSON is valid JSON5) for a loopback test session."""
    doc = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "listen": {"endpoints": listen or []},
        "connect": {"endpoints": connect or []},
    }
    path.write_text(json.dumps(doc, indent=2))
    return path


def hub_and_spoke(tmp: Path, n_spokes: int = 4) -> tuple[Path, list[Path]]:
    """One listening config and n configs that connect to it (each test gets its own port)."""
    port = free_port()
    hub = write_config(tmp / "zenoh-hub.json5", listen=[f"tcp/127.0.0.1:{port}"])
    spokes = [write_config(tmp / f"zenoh-spoke{i}.json5", listen=["tcp/127.0.0.1:0"],
                           connect=[f"tcp/127.0.0.1:{port}"]) for i in range(n_spokes)]
    return hub, spokes
