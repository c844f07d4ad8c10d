"""Length from force: ptca's PI length model against a forward stop-operator model in length (a prototype).

ptca's hysteresis-aware length model (``actuator/length.py``) is a Prandtl–Ishlinskii model *from* force:
x = b + Σ w_i play_{r_i}(u) + a2 u² + a3 u³, u = F − cP.  This benchmark compares it, side by side on the
same data, with the *forward* structure — force as a hysteretic function of length, inverted online:

    F − cP = a0 + a1 e + a2 e² + a3 e³ + Σ w_i stop_{r_i}(x),   e = x − x_ref (mm),  w_i ≥ 0

(stop operators = elastic–plastic elements; linear in its parameters, so identified by bounded least
squares with c among them; x_ref the shortest calibrated length).  Online, each sample solves the 1-D
equation for x with the current operator states, then commits the states: ``actuator/stop_length.py``
(tested; *not yet* what ``ptca calibrate`` / ``ptca estimate`` use).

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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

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
    from actuator.stop_length import fit_stop_length
    from sim import datasets
    from sim.plant import RigConfig
    from sim.reproduce import experiments as ex

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "iso.csv")
        datasets.write_csv(datasets.isobaric(rate_hz=50.0, seed=args.seed), path)
        rec = read_recording(path)
    params = calibrate([rec]).params
    stop = fit_stop_length(rec.force_n, rec.length_mm, rec.pressure_mpa)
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
    makers = (("PI (ptca)", lambda: PILengthEstimator(pi).update), ("stop model", lambda: stop.estimator().update))
    for name, make in makers:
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
