"""Paper-protocol data sets from the simulated rig (paper Sec. III-A, IV-B, V-B).

* ``isobaric`` — Sec. III-A / Fig. 4a, 5c, 6: pressure levels 0–0.65 MPa in 0.05 MPa steps; at each
  level the stage stretches the actuator from its zero-force length to 170 % of x0 in 2 % steps
  (move, then dwell) — or continuously with ``continuous=True`` — for three loading/unloading cycles.
* ``isometric`` — Sec. III-A / Fig. 4b, 5b: at fixed lengths 100–170 % of x0 in 5 % steps, the
  pressure is cycled five times 0 → 0.66 → 0 MPa in 0.02 MPa steps.
* ``fig7`` — Sec. V-B / Fig. 7: continuous cyclic stretching from the zero-force length to 170 %,
  the pressure stepped 0 → 0.65 MPa (0.05 MPa) after each cycle.
* ``fig11`` — Sec. VI-B / Fig. 11 (open loop): hanging mass at constant pressure with random
  weights put on and taken off; the length follows from force balance.
* ``rest`` — not in the paper: the actuator held at one length and pressure, the recording ``ptca noise``
  measures the reading's error budget on.

Every data set takes ``ldc=``: a table overriding the LDC's error budget (keys of :data:`LDC_OVERRIDES`, as
in ``sim/data/sensors.json`` ``ldc1614``; ``ptca noise -o`` writes one from a real rig's rest recording), and
``model_form=``: the scale of the simulated sample's model-form error (0 = the paper's L(F, P) exact, 1 = as
shipped; :attr:`sim.plant.RigConfig.model_form`), and ``inductance_p=``: another true L(F, P) (10 values, as
``actuator.json``'s; ``sim/data/rig_family.json`` has a family of them).

Each returns a :class:`Dataset` (columns as numpy arrays, in the CSV contract of
:mod:`actuator.recording`: ``t_s, inductance_uH, pressure_MPa, force_N, length_mm`` plus the
ground-truth columns ``true_force_N, true_length_mm, true_pressure_MPa``).  ``force_N`` is the
simulated load cell, ``length_mm`` the stage position (or the laser), ``inductance_uH`` the LDC
code converted back to µH.
"""

from __future__ import annotations

import csv
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.plant import RigConfig, RigPlant

__all__ = ["NAMES", "COLUMNS", "Dataset", "make_dataset", "write_csv", "isobaric", "isometric",
           "fig7", "fig11", "rest", "LDC_OVERRIDES"]

COLUMNS = ("t_s", "inductance_uH", "pressure_MPa", "force_N", "length_mm",
           "true_force_N", "true_length_mm", "true_pressure_MPa")
_FMT = ("{:.4f}", "{:.6f}", "{:.5f}", "{:.5f}", "{:.4f}", "{:.5f}", "{:.4f}", "{:.5f}")
_FIELDS = ("t_s", "inductance_uh", "pressure_mpa", "force_n", "length_mm",
           "true_force_n", "true_length_mm", "true_pressure_mpa")


@dataclass
class Dataset:
    """Columns (by CSV name) and what produced them."""

    name: str
    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        return len(self.columns["t_s"])


class _Recorder:
    """Drives a plant with simple script verbs and keeps every sample."""

    def __init__(self, plant: RigPlant, progress: Callable[[float], None] | None = None,
                 total_s: float | None = None) -> None:
        self.plant = plant
        self.rows: list[list[float]] = [[] for _ in _FIELDS]
        self._progress = progress
        self._total = total_s
        self._next_report = 0.0

    @property
    def t_s(self) -> float:
        return self.plant.n * self.plant.dt_s

    def _step(self) -> None:
        r = self.plant.step()
        for col, name in zip(self.rows, _FIELDS, strict=True):
            col.append(getattr(r, name))
        if self._progress is not None and self._total and self.t_s >= self._next_report:
            self._progress(min(0.99, self.t_s / self._total))
            self._next_report += self._total / 100.0

    def hold(self, seconds: float) -> None:
        for _ in range(max(1, int(round(seconds / self.plant.dt_s)))):
            self._step()

    def move_to(self, length_mm: float, speed_mm_s: float | None = None, timeout_s: float = 120.0) -> None:
        self.plant.set_stage(length_mm, speed_mm_s)
        n = int(timeout_s / self.plant.dt_s)
        while self.plant.fixture.moving and n > 0:
            self._step()
            n -= 1
        self._step()

    def pressure(self, mpa: float, settle_s: float = 0.0) -> None:
        self.plant.set_pressure(mpa)
        if settle_s > 0:
            self.hold(settle_s)

    def dataset(self, name: str, meta: dict) -> Dataset:
        cols = {c: np.asarray(v, dtype=float) for c, v in zip(COLUMNS, self.rows, strict=True)}
        return Dataset(name, cols, meta)


#: keys of an ``ldc`` override table (``sim/data/sensors.json`` block ``ldc1614``, or a budget measured with
#: ``ptca noise -o``) and the :class:`RigConfig` field each one sets
LDC_OVERRIDES = {"noise_uh": "ldc_noise_uh", "drift_sigma_uh": "ldc_drift_uh", "drift_tau_s": "ldc_drift_tau_s",
                 "spike_prob": "ldc_spike_prob", "spike_uh": "ldc_spike_uh"}


def _plant(x0_mm: float, seed: int, rate_hz: float, ldc: dict | None = None, model_form: float | None = None,
           inductance_p=None, **kw) -> RigPlant:
    """The data sets' rig; ``ldc`` overrides the LDC's error budget (keys of :data:`LDC_OVERRIDES`),
    ``model_form`` scales the model-form error (:attr:`sim.plant.RigConfig.model_form`), ``inductance_p``
    replaces the true inductance vector (10 values; e.g. a :func:`sim.physics.load_rig_family` rig's)."""
    if inductance_p is not None:
        kw["inductance_p"] = tuple(float(v) for v in inductance_p)
    for k, v in (ldc or {}).items():
        if k not in LDC_OVERRIDES:
            raise ValueError(f"unknown LDC key {k!r}; known: {', '.join(LDC_OVERRIDES)}")
        kw[LDC_OVERRIDES[k]] = float(v)
    return RigPlant(RigConfig(id="ds", fixture=kw.pop("fixture", "isobaric"), x0_mm=x0_mm, seed=seed,
                              sample_rate_hz=rate_hz, pressure_limit_mpa=0.9, model_form=model_form, **kw))


def _levels(top: float, step: float) -> list[float]:
    return [round(i * step, 6) for i in range(int(round(top / step)) + 1)]


def _grid_start(plant: RigPlant, p_mpa: float, step_frac: float) -> float:
    """Zero-force length at ``p_mpa`` rounded down to the stretch grid (fractions of x0)."""
    x0 = plant.cfg.x0_mm
    free = plant.actuator.free_length_mm(p_mpa)
    frac = math.floor(free / x0 / step_frac + 1e-9) * step_frac
    return max(frac, 0.5) * x0


def isobaric(x0_mm: float = 100.0, seed: int = 0, rate_hz: float = 100.0, *, continuous: bool = False,
             levels_mpa=None, cycles: int = 3, step_frac: float = 0.02, dwell_s: float = 0.2,
             speed_mm_s: float = 20.0, top_frac: float = 1.70, progress=None, ldc: dict | None = None,
             model_form: float | None = None, inductance_p=None) -> Dataset:
    """Isobaric stretching sweeps (module doc).  ``continuous``: constant stage speed, no steps."""
    plant = _plant(x0_mm, seed, rate_hz, ldc, model_form, inductance_p)
    levels = _levels(0.65, 0.05) if levels_mpa is None else list(levels_mpa)
    est = len(levels) * (2.0 + cycles * 2 * (1.2 * x0_mm / speed_mm_s
                                             + (0 if continuous else 60 * dwell_s)))
    rec = _Recorder(plant, progress, est)
    top = top_frac * x0_mm
    for p in levels:
        start = _grid_start(plant, p, step_frac)
        rec.move_to(start)
        rec.pressure(p, settle_s=1.0)
        for _ in range(cycles):
            if continuous:
                rec.move_to(top, speed_mm_s)
                rec.move_to(start, speed_mm_s)
                continue
            n = int(round((top - start) / (step_frac * x0_mm)))
            pts = [start + i * step_frac * x0_mm for i in range(n + 1)]
            for x in pts[1:] + pts[-2::-1]:
                rec.move_to(x, speed_mm_s)
                rec.hold(dwell_s)
        rec.pressure(0.0, settle_s=0.5)
    return rec.dataset("isobaric", {"x0_mm": x0_mm, "seed": seed, "rate_hz": rate_hz,
                                    "continuous": continuous, "levels_mpa": levels, "cycles": cycles})


def isometric(x0_mm: float = 100.0, seed: int = 0, rate_hz: float = 100.0, *, lengths_frac=None,
              cycles: int = 5, top_mpa: float = 0.66, step_mpa: float = 0.02, dwell_s: float = 0.2,
              progress=None, ldc: dict | None = None, model_form: float | None = None, inductance_p=None) -> Dataset:
    """Pressure cycles at fixed lengths (module doc).  The stage moves between lengths, vented."""
    plant = _plant(x0_mm, seed, rate_hz, ldc, model_form, inductance_p)
    lengths = [1.0 + 0.05 * i for i in range(15)] if lengths_frac is None else list(lengths_frac)
    ps = _levels(top_mpa, step_mpa)
    path = ps[1:] + ps[-2::-1]
    est = len(lengths) * (3.0 + cycles * len(path) * dwell_s)
    rec = _Recorder(plant, progress, est)
    for frac in lengths:
        rec.pressure(0.0)
        rec.move_to(frac * x0_mm)
        rec.hold(1.0)
        for _ in range(cycles):
            for p in path:
                rec.pressure(p, settle_s=dwell_s)
    rec.pressure(0.0, settle_s=0.5)
    return rec.dataset("isometric", {"x0_mm": x0_mm, "seed": seed, "rate_hz": rate_hz,
                                     "lengths_frac": lengths, "cycles": cycles})


def fig7(x0_mm: float = 100.0, seed: int = 0, rate_hz: float = 100.0, *, levels_mpa=None,
         speed_mm_s: float = 10.0, top_frac: float = 1.70, progress=None, ldc: dict | None = None,
         model_form: float | None = None, inductance_p=None) -> Dataset:
    """Validation run of Fig. 7: continuous cycles, pressure stepped after each one."""
    plant = _plant(x0_mm, seed, rate_hz, ldc, model_form, inductance_p)
    levels = _levels(0.65, 0.05) if levels_mpa is None else list(levels_mpa)
    est = len(levels) * (2.5 * x0_mm / speed_mm_s)
    rec = _Recorder(plant, progress, est)
    top = top_frac * x0_mm
    for p in levels:
        rec.pressure(p, settle_s=0.5)
        start = max(plant.actuator.free_length_mm(p), 0.5 * x0_mm)
        rec.move_to(start, speed_mm_s)
        rec.move_to(top, speed_mm_s)
        rec.move_to(start, speed_mm_s)
    return rec.dataset("fig7", {"x0_mm": x0_mm, "seed": seed, "rate_hz": rate_hz, "levels_mpa": levels})


def fig11(x0_mm: float = 100.0, seed: int = 0, rate_hz: float = 100.0, *, pressure_mpa: float = 0.3,
          duration_s: float = 120.0, mass_kg: float | None = None, progress=None,
          ldc: dict | None = None, model_form: float | None = None, inductance_p=None) -> Dataset:
    """Hanging mass with random weights on/off at constant pressure (open loop, Fig. 11 setup)."""
    plant = _plant(x0_mm, seed, rate_hz, ldc, model_form, inductance_p, fixture="isotonic", perturb=True,
                   mass_kg=mass_kg)
    rec = _Recorder(plant, progress, duration_s)
    rec.pressure(pressure_mpa)
    rec.hold(duration_s)
    return rec.dataset("fig11", {"x0_mm": x0_mm, "seed": seed, "rate_hz": rate_hz,
                                 "pressure_mpa": pressure_mpa,
                                 "events": list(plant.fixture.events)})


def rest(x0_mm: float = 100.0, seed: int = 0, rate_hz: float = 100.0, *, pressure_mpa: float = 0.3,
         length_frac: float = 1.3, duration_s: float = 600.0, progress=None, ldc: dict | None = None,
         model_form: float | None = None, inductance_p=None) -> Dataset:
    """The actuator held at one length and pressure (what ``ptca noise`` measures the reading's budget on)."""
    plant = _plant(x0_mm, seed, rate_hz, ldc, model_form, inductance_p)
    rec = _Recorder(plant, progress, duration_s + 3.0)
    rec.move_to(length_frac * x0_mm)
    rec.pressure(pressure_mpa, settle_s=2.0)
    rec.rows = [[] for _ in _FIELDS]  # keep the hold only: the move and the pressure step are not rest
    rec.hold(duration_s)
    return rec.dataset("rest", {"x0_mm": x0_mm, "seed": seed, "rate_hz": rate_hz, "pressure_mpa": pressure_mpa,
                                "length_frac": length_frac})


NAMES: dict[str, Callable[..., Dataset]] = {"isobaric": isobaric, "isometric": isometric,
                                             "fig7": fig7, "fig11": fig11, "rest": rest}


def make_dataset(name: str, **kw) -> Dataset:
    """Build a named data set (``NAMES``); keyword arguments go to its function."""
    try:
        fn = NAMES[name]
    except KeyError:
        raise ValueError(f"unknown data set {name!r}; known: {', '.join(NAMES)}") from None
    return fn(**kw)


def write_csv(ds: Dataset, path: str | os.PathLike[str]) -> None:
    """Write the CSV contract (header, one row per sample, NaN as an empty cell), atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    cols = [ds.columns[c] for c in COLUMNS]
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for row in zip(*(c.tolist() for c in cols), strict=True):
            w.writerow(["" if v != v else f.format(v) for f, v in zip(_FMT, row, strict=True)])
    os.replace(tmp, path)


def stderr_progress(label: str) -> Callable[[float], None]:
    """A progress callback drawing a bar on stderr (only when stderr is a terminal-ish stream)."""
    done = False

    def report(frac: float) -> None:
        nonlocal done
        if done:
            return
        done = frac >= 1.0
        n = int(frac * 30)
        sys.stderr.write(f"\r{label} [{'#' * n}{'.' * (30 - n)}] {frac * 100:5.1f}%")
        if frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return report
