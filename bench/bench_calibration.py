"""Benchmark: fit time of ``actuator.calibration.calibrate`` for ~100 k samples (target <= 5 s).

Run: ``.venv/bin/python bench/bench_calibration.py [--samples N] [--repeat R]``.  Prints wall and CPU
time (CPU time is the fairer figure on a loaded machine), the number of function evaluations and how
close the fitted L surface is to the true one.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# Small dense problems: multi-threaded BLAS only spins (and on a loaded machine, badly). Set before numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from actuator.calibration import calibrate  # noqa: E402
from actuator.model import inductance_uh  # noqa: E402
from actuator.recording import Recording  # noqa: E402
from tests.synthetic import P_DEMO, fig7_trace  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    levels = np.arange(0.0, 0.651, 0.05)
    cycle_s = args.samples / (100.0 * levels.size)
    tr = fig7_trace(rate_hz=100.0, cycle_s=cycle_s, noise_uh=0.03, spike_prob=0.01, seed=0)
    rec = Recording("bench", tr.t_s, tr.inductance_uh, tr.pressure_mpa, tr.force_n, tr.length_mm, tr.t_s.size)
    print(f"samples: {rec.n_rows}  (synthetic fig7 trace, 0.03 uH noise, 1 % spikes; load avg "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')})")
    walls, cpus = [], []
    for i in range(args.repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        res = calibrate([rec])
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        err = inductance_uh(res.params.inductance.array, tr.force_n, tr.pressure_mpa) - inductance_uh(
            P_DEMO, tr.force_n, tr.pressure_mpa)
        fit = res.inductance
        print(f"run {i + 1}: wall {walls[-1]:.2f} s, CPU {cpus[-1]:.2f} s; starts nfev "
              f"{[s['nfev'] for s in fit.starts]}, polish nfev {fit.nfev_polish}; R2 {fit.r2:.4f}, "
              f"RMSE {fit.rmse_uh:.4f} uH, |L_fit - L_true| max {np.abs(err).max():.4f} uH")
    print(f"fit time for {rec.n_rows} samples: best wall {min(walls):.2f} s, best CPU {min(cpus):.2f} s "
          f"(target <= 5 s) -> {'OK' if min(cpus) <= 5 else 'SLOW'}")


if __name__ == "__main__":
    main()
