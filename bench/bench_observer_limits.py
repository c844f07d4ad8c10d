"""What the simulated Fig. 7 allows: the observer against inversions that are told the true branch.

Builds the data ``ptca reproduce`` uses (sim isobaric calibration set → ``calibrate``; the Fig. 7 run, 100 Hz,
seed 3), then prints the force NRMSE (% of the true range) of

* the observer (``run_observer``) with and without the passage check;
* an *oracle* inversion of the zero-phase low-passed inductance (``sosfiltfilt``, 10 Hz) on the true side of
  the peak at every sample — with the fitted L(F, P), with the simulator's parameters p alone (no model-form
  error), and with the simulator's exact truth function.

The oracle rows bound what any observer can reach with that model and that sensor (noise, drift, residual
hysteresis stay in the data).  Takes ~1 min.

    .venv/bin/python bench/bench_observer_limits.py [--stride 5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.signal import butter, sosfiltfilt

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from actuator.model import inductance_uh  # noqa: E402
from actuator.observer import ObserverConfig, run_observer  # noqa: E402
from sim import datasets  # noqa: E402
from sim.physics import load_params, true_inductance_uh  # noqa: E402
from sim.reproduce import experiments as ex  # noqa: E402


def oracle(lf, pres, force, curve, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Invert ``curve(F_grid, P)`` at every ``stride``-th sample on the side of its peak the truth is on."""
    grid = np.linspace(0.0, 1.05 * float(force.max()), 1001)
    idx = np.arange(0, lf.size, stride)
    out = np.empty(idx.size)
    for n, i in enumerate(idx):
        lg = curve(grid, np.full_like(grid, pres[i]))
        k = int(np.argmax(lg))
        side = slice(0, k + 1) if force[i] <= grid[k] else slice(k, None)
        out[n] = grid[side][np.argmin(np.abs(lg[side] - lf[i]))]
    return idx, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stride", type=int, default=5, help="oracle on every N-th sample (default 5)")
    args = ap.parse_args()
    s = ex.settings(quick=False, seed=0)
    params = ex.characterise(s)["params"]
    ds = datasets.fig7(x0_mm=s.x0_mm, seed=s.seed + 3, rate_hz=s.fig7_rate_hz)
    c = ds.columns
    t, ell, pres, force = c["t_s"], c["inductance_uH"], c["pressure_MPa"], c["true_force_N"]
    rng = float(force.max() - force.min())

    def nrmse(e) -> float:
        return 100.0 * float(np.sqrt(np.mean(e ** 2))) / rng

    rows = []
    for pc in (False, True):
        est = run_observer(params, t, ell, pres, ObserverConfig(passage_check=pc), sample_rate_hz=s.fig7_rate_hz)
        rows.append((f"observer, passage check {'on' if pc else 'off'} (causal)", nrmse(est["force_n"] - force)))
    lf = sosfiltfilt(butter(3, 10.0, fs=s.fig7_rate_hz, output="sos"), ell)
    p_fit = np.asarray(params.inductance.p)
    ip = load_params().inductance
    curves = [("oracle branch, fitted L(F, P)", lambda f, pr: inductance_uh(p_fit, f, pr)),
              ("oracle branch, simulator's p without its model-form error",
               lambda f, pr: inductance_uh(np.asarray(ip.p), f, pr)),
              ("oracle branch, simulator's exact truth function", lambda f, pr: true_inductance_uh(ip, f, pr))]
    for name, curve in curves:
        idx, fo = oracle(lf, pres, force, curve, args.stride)
        rows.append((name + " (zero-phase L)", nrmse(fo - force[idx])))
    print(f"simulated Fig. 7: {t.size} samples at {s.fig7_rate_hz:g} Hz, force range {rng:.2f} N")
    for name, v in rows:
        print(f"  {name:<72s} force NRMSE {v:6.2f} %")


if __name__ == "__main__":
    main()
