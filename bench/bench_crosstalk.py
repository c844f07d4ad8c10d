"""Benchmark of crosstalk identification and compensation on the simulator (in-process, sim.plant).

    .venv/bin/python bench/bench_crosstalk.py [--seeds 4] [--seconds 8] [--run-seconds 16]

Prints:
* identification on 3 isometric rigs (105 mm, injected matrix tests/test_crosstalk.M_TRUE, the
  `ptca crosstalk identify` protocol in-process: vented reference, then a 0.3 ± 0.28 MPa 1 Hz sine
  on one actuator at a time): per seed the max |error|, the max |error|/CI95, and over all seeds the
  coverage (fraction of entries whose true value is inside the 95 % interval) and mean |z|;
* force-estimation NRMSE (HybridObserver, examples/params) on a multi-actuator run, the triple
  no crosstalk / uncompensated / compensated with the identified matrix (same seeds and physics);
* µs per Compensator.correct call.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actuator.crosstalk import Compensator, decouple, identify  # noqa: E402
from tests.test_crosstalk import IDS, M_TRUE, excite, force_nrmse, make_group, multi_drive, run  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=8.0, help="excitation per actuator")
    ap.add_argument("--run-seconds", type=float, default=16.0, help="multi-actuator run for the NRMSE")
    a = ap.parse_args()
    off = ~np.eye(3, dtype=bool)
    zs, inside, first = [], [], None
    print(f"identification: injected M = {M_TRUE[off].round(3).tolist()} (off-diagonal, row-major)")
    for seed in range(1, 3 * a.seeds + 1, 3):
        t0 = time.perf_counter()
        exps, ref = excite(make_group(M_TRUE, seed=seed), seconds=a.seconds)
        xt = identify(exps, IDS, ref)
        err = (xt.matrix - M_TRUE)[off]
        ci = xt.ci95[off]
        z = err / (ci / 1.959964)
        zs += list(z)
        inside += list(np.abs(err) <= ci)
        first = first or xt
        print(f"  seed {seed:2d}: max |err| {np.abs(err).max():.4f}, CI95 {ci.min():.4f}–{ci.max():.4f}, "
              f"max |err|/CI95 {np.max(np.abs(err) / ci):.2f}  ({time.perf_counter() - t0:.1f} s)")
    zs = np.array(zs)
    print(f"  coverage of the 95 % intervals: {np.mean(inside):.0%} of {len(inside)} entries; "
          f"mean |z| {np.mean(np.abs(zs)):.2f} (0.80 expected), mean z {zs.mean():+.2f}")

    clean = run(make_group(None, seed=11), multi_drive, a.run_seconds)
    coupled = run(make_group(M_TRUE, seed=11), multi_drive, a.run_seconds)
    comp = decouple(coupled["ind"].T, first.matrix, first.reference_uh).T
    args = (clean["pres"], clean["t"], clean["true_force"])
    n = [force_nrmse(x, *args) for x in (clean["ind"], coupled["ind"], comp)]
    print("force NRMSE (mean of 3 actuators; per actuator in brackets)")
    for label, v in zip(("no crosstalk", "uncompensated", "compensated"), n, strict=True):
        print(f"  {label:<14} {v.mean():.4f}  {np.round(v, 4).tolist()}")
    print(f"  compensated / no crosstalk = {n[2].mean() / n[0].mean():.3f}; "
          f"uncompensated / no crosstalk = {n[1].mean() / n[0].mean():.3f}")

    c = Compensator(first, "a2")
    vals = [10.1, 10.2]
    k = 20000
    t0 = time.perf_counter()
    for _ in range(k):
        c.correct(10.15, vals)
    print(f"Compensator.correct: {1e6 * (time.perf_counter() - t0) / k:.1f} µs per call")


if __name__ == "__main__":
    main()
