"""The forward stop-operator length model (actuator/stop_length.py): identification, online inversion
against a plain reference, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actuator.stop_length import StopLengthModel, fit_stop_length

X_LO, X_HI = 100.0, 170.0


def _trajectory(seed: int = 0):
    """Strokes of varying amplitude between the calibrated lengths, pressure stepped per stroke (mm, MPa)."""
    rng = np.random.default_rng(seed)
    xs, ps = [], []
    x = X_LO
    for level in np.linspace(0.0, 0.6, 7):
        for _ in range(3):
            top = rng.uniform(X_LO + 20.0, X_HI)
            bottom = rng.uniform(X_LO, X_LO + 15.0)
            for a, b in ((x, top), (top, bottom)):
                seg = np.linspace(a, b, 200)
                xs.append(seg)
                ps.append(np.full(seg.size, level))
            x = bottom
    return np.concatenate(xs), np.concatenate(ps)


def _true_model(x: np.ndarray, n: int = 7) -> StopLengthModel:
    """Thresholds by fit_stop_length's own rule on ``x``'s range, so that the fit can recover the model."""
    r = tuple(float(v) for v in np.arange(1, n + 1) * (0.3 * float(np.ptp(x)) / n))
    w = tuple(float(v) for v in 0.02 * np.exp(-np.arange(n) / 2.0))
    return StopLengthModel(x_ref_mm=float(x.min()), x_max_mm=float(x.max()), poly_n=(0.5, 0.02, 1e-4, 2e-6),
                           thresholds_mm=r, weights_n_per_mm=w, c_n_per_mpa=1.7)


def test_identification_recovers_a_stop_model_and_the_estimator_inverts_it():
    x, p = _trajectory()
    true = _true_model(x)
    f = true.force_n(x, p)
    assert f.min() > 0  # taut throughout: every sample carries length information
    fit = fit_stop_length(f, x, p)
    assert fit.thresholds_mm == pytest.approx(true.thresholds_mm)
    assert fit.c_n_per_mpa == pytest.approx(true.c_n_per_mpa, abs=1e-6)
    assert fit.weights_n_per_mm == pytest.approx(true.weights_n_per_mm, abs=1e-6)
    assert fit.rmse_n < 1e-8
    est = fit.estimator()
    xe = np.array([est.update(fi, pi) for fi, pi in zip(f.tolist(), p.tolist(), strict=True)])
    assert np.abs(xe - x).max() < 1e-4  # mm: the inverse follows every loop (return-point memory)


def _reference(model: StopLengthModel, force, pressure) -> np.ndarray:
    """Plain inverse: dense bisection on the batch model's terms, numpy clamps (what the estimator must equal)."""
    r = np.asarray(model.thresholds_mm)
    w = np.asarray(model.weights_n_per_mm)
    a0, a1, a2, a3 = model.poly_n
    span = model.x_max_mm - model.x_ref_mm

    def u(x, z):
        zz = np.full(r.size, x) if z is None else np.clip(z, x - r, x + r)
        e = x - model.x_ref_mm
        return a0 + a1 * e + a2 * e**2 + a3 * e**3 + float(np.dot(w, x - zz)), zz

    out, z, xl = [], None, None
    for f, p in zip(force, pressure, strict=True):
        target = max(f, 0.0) - model.c_n_per_mpa * p
        if z is None:
            lo, hi = model.x_ref_mm - 0.25 * span, model.x_max_mm + 0.25 * span
        else:
            lo, hi = xl - span, xl + span
        for _ in range(200):
            m = 0.5 * (lo + hi)
            lo, hi = (m, hi) if u(m, z)[0] < target else (lo, m)
        xl = 0.5 * (lo + hi)
        z = np.full(r.size, xl) if z is None else u(xl, z)[1]
        out.append(xl)
    return np.array(out)


def test_estimator_equals_the_plain_reference_including_slack_and_jumps():
    rng = np.random.default_rng(3)
    x, p = _trajectory(1)
    model = _true_model(x)
    f = model.force_n(x, p)[::7] + rng.normal(0.0, 0.05, x[::7].size)  # noisy, so reversals are everywhere
    f[50:60] = -0.2  # slack: the zero-force length
    f[200] += 0.8  # a jump
    p = p[::7]
    est = model.estimator()
    xe = np.array([est.update(fi, pi) for fi, pi in zip(f.tolist(), p.tolist(), strict=True)])
    ref = _reference(model, f.tolist(), p.tolist())
    assert np.abs(xe - ref).max() < 1e-6
    est.reset()
    assert est.state is None and est.update(float(f[0]), float(p[0])) == pytest.approx(ref[0], abs=1e-6)


@pytest.mark.parametrize("change, message", [
    ({"weights_n_per_mm": (0.01, -0.01)}, "weights must be >= 0"),
    ({"thresholds_mm": (5.0, 5.0)}, "ascending"),
    ({"thresholds_mm": (0.0, 5.0)}, "ascending"),
    ({"x_max_mm": 90.0}, "x_max_mm must exceed"),
    ({"c_n_per_mpa": math.nan}, "finite"),
    ({"weights_n_per_mm": (0.01,)}, "one weight per threshold"),
])
def test_bad_models_are_refused(change, message):
    kw = dict(x_ref_mm=100.0, x_max_mm=170.0, poly_n=(0.0, 0.02, 0.0, 0.0), thresholds_mm=(5.0, 10.0),
              weights_n_per_mm=(0.01, 0.01), c_n_per_mpa=1.7)
    kw.update(change)
    with pytest.raises(ValueError, match=message):
        StopLengthModel(**kw)


def test_fit_refuses_data_without_taut_samples():
    x = np.linspace(100.0, 150.0, 100)
    with pytest.raises(ValueError, match="too few taut samples"):
        fit_stop_length(np.zeros(100), x, np.zeros(100))
    with pytest.raises(ValueError, match="too few taut samples"):  # no complete row at all
        fit_stop_length(np.full(100, np.nan), x, np.zeros(100))


# ------------------------------------------------------------- parameter file and CLI (opt-in model)
def test_cli_calibrate_length_model_stop_stores_it_and_estimate_uses_it(tmp_path):
    """``ptca calibrate --length-model stop`` writes a ``stop-length`` section that loads back equal, the live
    process's ``estimator_for`` streams it, and ``ptca estimate`` uses it by default; on the simulated rig its
    length error from the true force is below the PI model's (bench/bench_length_models.py)."""
    import json

    from actuator.length import estimator_for
    from actuator.params import ActuatorParams
    from actuator.recording import read_recording
    from actuator.stop_length import StopLengthEstimator
    from sim import datasets
    from tests.test_length import _metric
    from tests.test_offline_cli import ptca

    iso = datasets.isobaric(seed=1, rate_hz=20.0, levels_mpa=[0.0, 0.2, 0.4, 0.6], cycles=1)
    fig7 = datasets.fig7(seed=3, rate_hz=50.0, levels_mpa=[0.0, 0.3, 0.6])
    cal, val = tmp_path / "iso.csv", tmp_path / "fig7.csv"
    datasets.write_csv(iso, cal)
    datasets.write_csv(fig7, val)
    out = {}
    for kind in ("pi", "stop"):
        params = tmp_path / f"{kind}.json"
        r = ptca("calibrate", cal, "-o", params, "--starts", "2", "--length-model", kind)
        assert r.returncode == 0, r.stderr
        out[kind] = (params, r)
    params, r = out["stop"]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("length model"))
    assert "forward stop operators" in line and "vs Eq. 1" in line
    doc = json.loads(params.read_text())
    assert doc["hysteresis"]["kind"] == "stop-length" and doc["fit"]["length_model"]["kind"] == "stop-length"
    loaded = ActuatorParams.load(params)
    assert loaded.hysteresis.to_json_dict() == doc["hysteresis"]
    assert isinstance(estimator_for(loaded), StopLengthEstimator)
    # the model alone, fed the held-out run's true force: better than the PI model
    c = read_recording(val)
    truth = datasets.fig7(seed=3, rate_hz=50.0, levels_mpa=[0.0, 0.3, 0.6]).columns
    f, pres, x = truth["true_force_N"], c.pressure_mpa, truth["true_length_mm"]
    taut = f > 0.05
    rmse = {k: float(np.sqrt(np.mean((ActuatorParams.load(out[k][0]).hysteresis.length_mm(f, pres) - x)[taut] ** 2)))
            for k in out}
    assert rmse["stop"] < rmse["pi"], rmse
    est = ptca("estimate", val, "--params", params, "-o", tmp_path / "est.csv")
    assert est.returncode == 0, est.stderr
    assert "length model: forward stop operators" in est.stdout
    assert _metric(est.stdout, "length") > 0


def test_a_bad_stop_length_section_is_one_line_naming_it(tmp_path):
    from actuator.calibration import CalibrationOptions, calibrate
    from actuator.errors import InputError
    from actuator.params import ActuatorParams
    from actuator.recording import read_recording
    from tests.test_offline_cli import CAL

    res = calibrate([read_recording(CAL)], CalibrationOptions(length_model="stop", n_starts=2))
    p = tmp_path / "p.json"
    res.params.save(p)
    import json

    doc = json.loads(p.read_text())
    doc["hysteresis"]["weights_n_per_mm"][0] = -1.0
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"hysteresis.*weights must be >= 0"):
        ActuatorParams.load(p)
    doc["hysteresis"]["poly_n"] = [1.0, 2.0]
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"hysteresis.*poly_n: must be a list of 4 numbers"):
        ActuatorParams.load(p)
    with pytest.raises(ValueError, match="length_model must be 'pi' or 'stop'"):
        CalibrationOptions(length_model="preisach")
