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
