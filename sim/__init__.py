"""Simulated FR-PTCA rigs: physics (:mod:`sim.physics`), sensors, fixtures, plants, paper-protocol
data sets (:mod:`sim.datasets`) and virtual serial rigs (:mod:`sim.rig`).

Nothing below ``sim`` imports it except tests, benchmarks and the CLI.  Submodules are imported
lazily so ``import sim`` stays cheap.
"""

from __future__ import annotations

import importlib

__all__ = [
    "physics",
    "sensors",
    "fixtures",
    "plant",
    "datasets",
    "rig",
    "RigConfig",
    "RigPlant",
    "PlantGroup",
    "Reading",
    "load_params",
]

_LAZY = {
    "RigConfig": "sim.plant",
    "RigPlant": "sim.plant",
    "PlantGroup": "sim.plant",
    "Reading": "sim.plant",
    "load_params": "sim.physics",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in ("physics", "sensors", "fixtures", "plant", "datasets", "rig"):
        return importlib.import_module(f"sim.{name}")
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
