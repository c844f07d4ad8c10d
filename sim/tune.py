"""Re-derive the force parameters in ``sim/data/actuator.json`` (provenance of the numbers).

Runs the simulated isobaric protocol (:func:`sim.datasets.isobaric`, 20 Hz for speed) and adjusts
the linear stiffness k1, the cubic stiffening and the pressure coefficient c (the stop weights
are fixed by the loop gap, 0.6 N) with
``scipy.optimize.least_squares`` until the paper's linear fit F = k(x − x0) + cP gives
k = 38.6 N/m, c = 1.631 N/MPa and the peak force is 4.6 N (paper Sec. III-A).  Prints the values
to paste into the data file.  ``python -m sim.tune`` (takes ~1 min).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim import datasets
from sim.physics import SimParams, load_params

__all__ = ["linear_fit", "force_params", "main"]

_R = np.linspace(0.05, 0.35, 7)
GAP_N = 0.6


def force_params(base: SimParams, linear: float, cubic: float, c: float) -> SimParams:
    """Stop weights ∝ exp(−r/0.1) scaled to a saturated loop gap 2 Σ w r = GAP_N."""
    g = np.exp(-_R / 0.1)
    g = g * (GAP_N / 2.0) / float(np.dot(g, _R))
    w = tuple(round(float(v), 5) for v in g)
    return dataclasses.replace(base, force=dataclasses.replace(
        base.force, stop_thresholds_strain=tuple(round(float(r), 4) for r in _R), stop_weights_n=w,
        linear_n=round(float(linear), 4), cubic_n=round(float(cubic), 4), c_n_per_mpa=round(float(c), 4)))


def linear_fit(columns: dict, x0_mm: float = 100.0) -> tuple[float, float, float]:
    """(k N/m, c N/MPa, peak force N) of the paper's Eq. 1 fitted to loaded samples (F > 0.01 N)."""
    f, x, p = columns["force_N"], columns["length_mm"], columns["pressure_MPa"]
    m = f > 0.01
    a = np.stack([(x[m] - x0_mm) * 1e-3, p[m]], 1)
    sol, *_ = np.linalg.lstsq(a, f[m], rcond=None)
    return float(sol[0]), float(sol[1]), float(np.nanmax(f))


def main() -> None:
    from scipy.optimize import least_squares

    from sim import plant

    base = load_params()

    def metrics(sp: SimParams) -> tuple[float, float, float]:
        orig = plant.load_params
        plant.load_params = lambda d=None: sp
        try:
            return linear_fit(datasets.isobaric(rate_hz=20.0).columns)
        finally:
            plant.load_params = orig

    def res(q):
        k, c, fmax = metrics(force_params(base, *q))
        return [(k - 38.6) / 0.5, (c - 1.631) / 0.01, (fmax - 4.6) / 0.05]

    sol = least_squares(res, [2.0, 6.5, 1.53], bounds=([0.1, 0, 0.5], [5, 20, 3]), diff_step=1e-3)
    sp = force_params(base, *sol.x)
    print("stop_thresholds_strain", list(sp.force.stop_thresholds_strain))
    print("stop_weights_n", list(sp.force.stop_weights_n), "linear_n", sp.force.linear_n)
    print("cubic_n", sp.force.cubic_n, "c_n_per_mpa", sp.force.c_n_per_mpa)
    print("k, c, Fmax at 20 Hz:", metrics(sp))


if __name__ == "__main__":
    main()
