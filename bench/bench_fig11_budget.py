"""The simulated Fig. 11 (load perturbation) on chosen inductance error budgets: the paper's method against
ptca's defaults.

The companion of ``bench_observer_budget_map.py`` (Fig. 7) for the paper's other single-actuator result with
a published error (Fig. 11: force RMSE 0.026 / 0.035 N, |error| ≤ 0.09 N).  Per budget point (white noise
µH rms, drift µH rms with τ 60 s, model-form error × ``shape_cubic``, 1 the pooled-fit amplitude) and seed: the isobaric
calibration set at 50 Hz with that budget, ``ptca calibrate`` defaults, then ``ptca reproduce``'s two Fig. 11
trials — (a) the length loop closed on the laser, (b) on the self-sensed length (``sim.reproduce.experiments
.fig11``, seed S) — once with the paper's method (the hybrid observer with ptca's additions off) and once
with the observer's defaults.  Prints the force RMSE and largest |error| per trial, then means over seeds.

Deterministic.  ~20 s per point and seed on one CPU of this 2-vCPU VM.

    .venv/bin/python bench/bench_fig11_budget.py [--points 0.010,0,0 0.015,0.01,1] [--seeds 0,1,2,3] [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_observer_error_budget import budget_params  # noqa: E402

OBSERVERS = ("paper", "ptca")


def _job(noise_uh: float, drift_uh: float, shape: float, seed: int) -> dict:
    from actuator.calibration import calibrate
    from actuator.observer import HybridObserver, ObserverConfig
    from actuator.recording import read_recording
    from sim import datasets, plant
    from sim.reproduce import experiments as ex

    warnings.simplefilter("ignore", RuntimeWarning)
    sp = budget_params(noise_uh, drift_uh, shape)
    plant.load_params = lambda d=None: sp  # this worker process only (max_tasks_per_child=1)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "iso.csv")
        datasets.write_csv(datasets.isobaric(rate_hz=50.0, seed=seed), path)
        fit = calibrate([read_recording(path)])
    paper = ObserverConfig.paper_method()
    out: dict = {"point": (noise_uh, drift_uh, shape), "seed": seed}
    for name, cfg in (("paper", paper), ("ptca", None)):
        # the closed loop builds its observer from the parameters only; give it this configuration
        ex.HybridObserver = lambda params, *a, _c=cfg, **k: HybridObserver(params, _c, **k)
        trials = ex.fig11(ex.Settings(seed=seed), fit.params)["trials"]
        out[name] = [(t["force"]["rmse"], t["force"]["max_abs"]) for t in trials]
    return out


def _point(text: str, ap: argparse.ArgumentParser) -> tuple[float, float, float]:
    try:
        w, d, s = (float(v) for v in text.split(","))
    except ValueError:
        ap.error(f"--points: {text!r} is not WHITE,DRIFT,SHAPE (three numbers)")
    if not (0.0 < w <= 0.1 and 0.0 <= d <= 0.1 and 0.0 <= s <= 1.0):
        ap.error(f"--points: {text!r} out of range (white in (0, 0.1] uH, drift in [0, 0.1] uH, shape in [0, 1])")
    return w, d, s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", nargs="+", default=["0.010,0,0", "0.015,0.01,1"], metavar="W,D,S",
                    help="budget points: white noise uH, drift uH, model-form scale (default 0.010,0,0 and the "
                    "pooled-fit 0.015,0.01,1)")
    ap.add_argument("--seeds", default="0,1,2,3", help="comma-separated seeds (default 0,1,2,3)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    args = ap.parse_args(argv)
    points = [_point(p, ap) for p in args.points]
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds: {args.seeds!r} is not a comma-separated list of integers")
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    jobs = [(w, d, s, seed) for (w, d, s) in points for seed in seeds]
    print(f"{len(jobs)} runs on {args.jobs} workers ...", file=sys.stderr, flush=True)
    rows = []
    with ProcessPoolExecutor(args.jobs, max_tasks_per_child=1) as exe:
        for k, r in enumerate(exe.map(_job, *zip(*jobs, strict=True)), 1):
            rows.append(r)
            print(f"\r  {k}/{len(jobs)} done", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    print("force RMSE N / largest |error| N, trials (a) laser loop, (b) self-sensed loop; paper: 0.026 / 0.035 N, "
          "|error| <= 0.09 N")
    print("noise uH  drift uH  shape  seed" + "".join(f"{o + ' (a)':>17}{o + ' (b)':>17}" for o in OBSERVERS))
    for r in rows:
        n, d, s = r["point"]
        cells = "".join(f"   {rm:6.3f} {mx:6.2f}" for o in OBSERVERS for rm, mx in r[o])
        print(f"{n:8.3f} {d:9.4f} {s:6.2f} {r['seed']:5d}{cells}")
    print("\nmean RMSE (a) / (b), largest |error| (a) / (b) over seeds")
    for pt in dict.fromkeys(r["point"] for r in rows):
        sel = [r for r in rows if r["point"] == pt]
        for o in OBSERVERS:
            rm = [np.mean([r[o][k][0] for r in sel]) for k in (0, 1)]
            mx = [np.max([r[o][k][1] for r in sel]) for k in (0, 1)]
            print(f"{pt[0]:8.3f} {pt[1]:9.4f} {pt[2]:6.2f}  {o:>5}: {rm[0]:.3f} / {rm[1]:.3f} N, "
                  f"{mx[0]:.2f} / {mx[1]:.2f} N")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
