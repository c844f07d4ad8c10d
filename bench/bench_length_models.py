"""Length from force: ptca's PI length model against a forward stop-operator model in length (a prototype).

ptca's hysteresis-aware length model (``actuator/length.py``) is a Prandtl–Ishlinskii model *from* force:
x = b + Σ w_i play_{r_i}(u) + a2 u² + a3 u³, u = F − cP.  This benchmark compares it, side by side on the
same data, with the *forward* structure — force as a hysteretic function of length, inverted online:

    F − cP = a0 + a1 e + a2 e² + a3 e³ + Σ w_i stop_{r_i}(x),   e = x − x_ref (mm),  w_i ≥ 0

(stop operators = elastic–plastic elements; linear in its parameters, so identified by bounded least
squares with c among them; x_ref the shortest calibrated length).  Online, each sample solves the monotone
1-D equation for x with the current operator states (bisection), then commits the states.  The prototype
lives in this file only; it is *not* what ``ptca calibrate`` / ``ptca estimate`` use.

Data: the calibration ``ptca sim dataset isobaric --rate-hz 50 --seed S`` (both models identified on it);
then, with the simulator's true force as the input (what the length models alone can do):

* ``isotonic``: Table I's hanging-mass run (0.1 kg, length loop on the laser, sine 0.05 Hz, 120 ± 8 mm),
  scored after 25 s: mean and RMSE of the length error (mm), from the true force and from the force the
  observer estimated in that run (the paper model's calibration, defaults);
* ``fig7``: ``ptca sim dataset fig7`` (100 Hz, seed S+3): length RMSE on taut samples (F > 0.05 N) and on
  slack ones, where length is not observable from force at all.

About 1 min.

    .venv/bin/python bench/bench_length_models.py [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import lsq_linear

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

N_STOPS = 8
STOP_SPAN_MM = 35.0  # thresholds 0 … 35 mm (0 = the identity, dropped: it is the a1 term)
SLACK_FRACTION = 0.02


def _plays(x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(n, len(r)) play outputs along x, starting relaxed at x[0]."""
    out = np.empty((x.size, r.size))
    z = np.full(r.size, float(x[0]))
    for t, xt in enumerate(x):
        z = np.minimum(np.maximum(z, xt - r), xt + r)
        out[t] = z
    return out


class StopLengthModel:
    """Forward stop-operator model F − cP = poly3(x − x_ref) + Σ w_i stop_{r_i}(x) (module doc)."""

    def __init__(self, force_n, length_mm, pressure_mpa) -> None:
        f, x, p = (np.asarray(a, float) for a in (force_n, length_mm, pressure_mpa))
        ok = np.isfinite(f) & np.isfinite(x) & np.isfinite(p)
        f, x, p = f[ok], x[ok], p[ok]
        self.x_ref = float(x.min())
        self.r = np.linspace(0.0, STOP_SPAN_MM, N_STOPS)
        stops = x[:, None] - _plays(x, self.r)
        e = x - self.x_ref
        a = np.column_stack([np.ones_like(e), e, e**2, e**3, stops[:, 1:], p])
        taut = f > SLACK_FRACTION * f.max()
        lo = np.r_[np.full(4, -np.inf), np.zeros(N_STOPS - 1), -np.inf]
        sol = lsq_linear(a[taut], f[taut], bounds=(lo, np.full(a.shape[1], np.inf)), method="bvls")
        self.coef = sol.x
        self.c_n_per_mpa = float(sol.x[-1])
        self.rmse_n = float(np.sqrt(np.mean((a[taut] @ sol.x - f[taut]) ** 2)))

    def _force(self, x: float, z: np.ndarray) -> tuple[float, np.ndarray]:
        zz = np.minimum(np.maximum(z, x - self.r), x + self.r)
        e = x - self.x_ref
        c = self.coef
        return c[0] + e * (c[1] + e * (c[2] + e * c[3])) + float(np.dot(c[4:-1], (x - zz)[1:])), zz

    def estimator(self):
        model = self
        state: dict = {"z": None, "x": None}

        def update(force_n: float, pressure_mpa: float) -> float:
            u = max(force_n, 0.0) - model.c_n_per_mpa * pressure_mpa  # slack: the zero-force length
            z, x_last = state["z"], state["x"]
            lo, hi = ((model.x_ref - 20.0, model.x_ref + 150.0) if z is None else (x_last - 40.0, x_last + 40.0))
            for _ in range(50):
                m = 0.5 * (lo + hi)
                v, _ = model._force(m, np.full(model.r.size, m) if z is None else z)
                lo, hi = (m, hi) if v < u else (lo, m)
            x = 0.5 * (lo + hi)
            state["z"] = model._force(x, np.full(model.r.size, x) if z is None else z)[1]
            state["x"] = x
            return x

        return update


def _run(update, force, pressure) -> np.ndarray:
    return np.array([update(f, p) for f, p in zip(force.tolist(), pressure.tolist(), strict=True)])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)
    from actuator.calibration import calibrate
    from actuator.control import ControllerConfig, ControlMode, Feedback, make_trajectory
    from actuator.length import PILengthEstimator
    from actuator.recording import read_recording
    from sim import datasets
    from sim.plant import RigConfig
    from sim.reproduce import experiments as ex

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "iso.csv")
        datasets.write_csv(datasets.isobaric(rate_hz=50.0, seed=args.seed), path)
        rec = read_recording(path)
    params = calibrate([rec]).params
    stop = StopLengthModel(rec.force_n, rec.length_mm, rec.pressure_mpa)
    pi = params.hysteresis
    print(f"identified on {rec.force_n.size} isobaric samples: PI c = {pi.c_n_per_mpa:.3f} N/MPa, length RMSE "
          f"{pi.rmse_mm:.2f} mm; stop model c = {stop.c_n_per_mpa:.3f} N/MPa, force RMSE {stop.rmse_n:.4f} N "
          "(simulator's true c: 1.7705)")

    s = ex.settings(quick=False, seed=args.seed)
    _label, shape, freq = ex.LENGTH_TRAJECTORIES[0]
    rig = RigConfig(id="t1", fixture="isotonic", x0_mm=s.x0_mm, sample_rate_hz=s.ctl_rate_hz, seed=s.seed + 104,
                    loadcell=False, laser=True, mass_kg=s.length_mass_kg)
    ctl = ControllerConfig(mode=ControlMode.LENGTH, feedback=Feedback.SENSOR, dynamic=params.dynamic,
                           load_n=s.length_mass_kg * ex.G)
    ref = make_trajectory(shape, freq, s.length_amplitude_mm, s.length_offset_mm, start_s=s.lead_in_s)
    run = ex.closed_loop(params, rig, ctl, ref, s.lead_in_s + 3.0 / freq)
    f7 = datasets.fig7(x0_mm=s.x0_mm, seed=s.seed + 3, rate_hz=100.0).columns
    k = run["t_s"] > 25.0
    taut = f7["true_force_N"] > 0.05
    print("length error (mm)   isotonic, true force   isotonic, observer's force   fig7 true force, RMSE")
    print(f"{'model':<12} {'mean':>13} {'RMSE':>8} {'mean':>16} {'RMSE':>8} {'taut':>14} {'slack':>8}")
    for name, make in (("PI (ptca)", lambda: PILengthEstimator(pi).update), ("stop (proto)", stop.estimator)):
        xt = run["true_length_mm"][k]
        e_iso = _run(make(), run["true_force_n"], run["pressure_mpa"])[k] - xt
        e_obs = _run(make(), run["force_est_n"], run["pressure_mpa"])[k] - xt
        e_f7 = _run(make(), f7["true_force_N"], f7["pressure_MPa"]) - f7["true_length_mm"]
        print(f"{name:<12} {e_iso.mean():13.2f} {np.sqrt(np.mean(e_iso**2)):8.2f} {e_obs.mean():16.2f} "
              f"{np.sqrt(np.mean(e_obs**2)):8.2f} {np.sqrt(np.mean(e_f7[taut] ** 2)):14.2f} "
              f"{np.sqrt(np.mean(e_f7[~taut] ** 2)):8.2f}")
    print(f"(fig7: {100 * np.mean(~taut):.0f} % of samples slack)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
