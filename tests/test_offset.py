"""actuator.offset.OffsetBounds: equal to a plain reference, and what it does to the observer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from actuator.model import inductance_uh
from actuator.observer import HybridObserver, ObserverConfig, _ind, lams_function, peak_force_n
from actuator.offset import OffsetBounds
from tests.synthetic import P_DEMO
from tests.test_observer import demo_params

RATE = 100.0


def strokes(offset_uh, *, n=8, top_n=4.0, rest_s=2.0, ramp_s=6.0, p_mpa=0.3, noise_uh=0.01, seed=0):
    """Force 0 → top → 0 in triangles with a rest at zero force before each, constant pressure, the demo
    model's inductance plus white noise plus ``offset_uh(t)``."""
    per = rest_s + 2.0 * ramp_s
    t = np.arange(0.0, n * per, 1.0 / RATE)
    ph = t % per
    f = np.where(ph < rest_s, 0.0, np.where(ph < rest_s + ramp_s, top_n * (ph - rest_s) / ramp_s,
                                            top_n * (1.0 - (ph - rest_s - ramp_s) / ramp_s)))
    pres = np.full_like(t, p_mpa)
    ind = inductance_uh(P_DEMO, f, pres) + np.random.default_rng(seed).normal(0.0, noise_uh, t.size) + offset_uh(t)
    return t, ind, pres, f


def _model_refs(params):
    lams = lams_function(params)

    def peak(p):
        lam = lams(p)
        return _ind(peak_force_n(*lam[1:4]), *lam)

    return peak, (lambda p: _ind(0.0, *lams(p)))


def reference(t, ind, pres, peak, zero, sig, rng, rho, k=1.5, tau=0.16, ptol=0.004, warm=2.0):
    """Plain version for a uniform sample rate: median of three and the two one-pole low-passes with
    numpy/scipy (lfilter), then the bounds in a loop."""
    dt = t[1] - t[0]
    a = dt / (tau + dt)
    pad = np.concatenate(([ind[0], ind[0]], ind))
    med = np.median(np.stack([pad[2:], pad[1:-1], pad[:-2]]), axis=0)

    def smooth(x):
        y1 = lfilter([a], [1.0, -(1.0 - a)], x[1:], zi=[(1.0 - a) * x[0]])[0]
        y2 = lfilter([a], [1.0, -(1.0 - a)], y1, zi=[(1.0 - a) * x[0]])[0]
        return np.concatenate(([x[0]], y2))

    med[0] = ind[0]
    l2, p2 = smooth(med), smooth(pres)
    b2 = (1.0 - a) ** 2
    m = k * sig * math.sqrt(a ** 4 * (1.0 + b2) / (1.0 - b2) ** 3)
    out = np.zeros(t.size)
    lb, ub, d = -rng, rng, 0.0
    for i in range(1, t.size):
        lb, ub = max(lb - rho * dt, -rng), min(ub + rho * dt, rng)
        if i * dt >= warm - 1e-9 and abs(pres[i] - p2[i]) <= ptol:
            lb = max(lb, min(l2[i] - peak(p2[i]), rng))
            ub = min(ub, max(l2[i] - zero(p2[i]), -rng))
        d = min(max(0.0, lb - m), ub + m)
        out[i] = d
    return out


def test_equal_to_the_plain_reference():
    pr = demo_params()
    peak, zero = _model_refs(pr)
    t, ind, pres, _ = strokes(lambda t: 0.02 * np.sin(2 * np.pi * t / 120.0))
    ob = OffsetBounds(peak, zero, 0.01, 0.03, relax_uh_per_s=0.05 / 60.0, settle_mpa=1e-9 + 0.004)
    got = np.array([ob.update(a, b, c) for a, b, c in zip(ind.tolist(), pres.tolist(), t.tolist(), strict=True)])
    ref = reference(t, ind, pres, peak, zero, 0.01, 0.03, 0.05 / 60.0)
    # the peak/zero cache is refreshed when the smoothed pressure moves by > 1e-3 MPa: at a constant pressure it
    # is the same value, so the two agree to rounding
    np.testing.assert_allclose(got, ref, atol=1e-12, rtol=0)
    assert np.ptp(got) > 0.02  # it did move


def test_follows_an_offset_from_either_side_and_stays_at_zero_without_one():
    pr = demo_params()
    peak, zero = _model_refs(pr)
    for off, lo, hi in ((0.0, -0.001, 0.001), (0.02, 0.008, 0.021), (-0.02, -0.021, -0.005)):
        t, ind, pres, _ = strokes(lambda t, o=off: np.full_like(t, o))
        ob = OffsetBounds(peak, zero, 0.01, 0.03)
        d = np.array([ob.update(a, b, c) for a, b, c in zip(ind.tolist(), pres.tolist(), t.tolist(), strict=True)])
        late = t > 20.0
        assert lo <= d[late].min() and d[late].max() <= hi, (off, d[late].min(), d[late].max())
        if off < 0:  # learnt at rest (zero force): within a few nH there
            rest = late & (t % 14.0 > 1.5) & (t % 14.0 < 2.0)
            assert np.abs(d[rest] - off).max() < 0.003
        if off > 0:  # learnt at the peak crossings, relaxed (0.05 µH/min) in between
            assert np.percentile(d[late], 90) > 0.016 and np.median(d[late]) > 0.013, np.median(d[late])
    assert ob.lower_uh <= ob.upper_uh


def test_observer_with_offset_bounds():
    """A slow ±0.02 µH drift of the reading: the passages through the peak go wrong without the front-end
    (19.6 % NRMSE, measured), much less with it (14.5 %); with a constant +0.02 µH, 14.7 → 2.5 %; without
    drift nothing changes (1.24 %)."""
    pr = demo_params(force_process_n_per_s2=1.0)
    res = {}
    for name, off in (("none", lambda t: 0.0 * t), ("plus", lambda t: 0.02 + 0.0 * t),
                      ("sine", lambda t: 0.02 * np.sin(2 * np.pi * t / 120.0))):
        t, ind, pres, f = strokes(off)
        for on in (False, True):
            obs = HybridObserver(pr, ObserverConfig(offset_bounds=on))
            fe = np.array([obs.step(a, b, c).force_n for a, b, c in zip(ind.tolist(), pres.tolist(), t.tolist(),
                                                                        strict=True)])
            res[name, on] = 100.0 * np.sqrt(np.mean((fe - f) ** 2)) / np.ptp(f)
            if not on:
                assert obs.offset_uh == 0.0
    assert res["none", True] == pytest.approx(res["none", False], abs=0.05)
    assert res["plus", True] < 0.3 * res["plus", False]
    assert res["sine", True] < 0.85 * res["sine", False]


def test_bad_arguments_and_inputs():
    peak, zero = _model_refs(demo_params())
    for kw in ({"noise_uh": 0.0}, {"range_uh": -1.0}, {"smooth_s": math.nan}):
        args = {"noise_uh": 0.01, "range_uh": 0.03} | kw
        with pytest.raises(ValueError, match="offset bounds"):
            OffsetBounds(peak, zero, args["noise_uh"], args["range_uh"], **{k: v for k, v in kw.items()
                                                                           if k == "smooth_s"})
    with pytest.raises(ValueError, match="relax_uh_per_s"):
        OffsetBounds(peak, zero, 0.01, 0.03, relax_uh_per_s=-1.0)
    ob = OffsetBounds(peak, zero, 0.01, 0.03)
    assert ob.update(10.0, 0.3, 0.0) == 0.0
    assert ob.update(math.nan, 0.3, 0.01) == 0.0 and ob.update(10.0, 0.3, 0.0) == 0.0  # NaN; time backwards
    with pytest.raises(ValueError, match="offset_relax_uh_per_min"):
        ObserverConfig(offset_relax_uh_per_min=-0.1)
    with pytest.raises(ValueError, match="offset_bounds"):
        ObserverConfig(offset_bounds=1)
    with pytest.raises(ValueError, match="offset_margin_sigmas"):
        ObserverConfig(offset_margin_sigmas=-1.0)
