"""actuator.ranges: the sample against the parameter file's calibration (OUT_OF_RANGE, ptca estimate's warnings)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from actuator.model import InductanceModel, inductance_uh
from actuator.params import ActuatorParams, NoiseLevels, Ranges
from actuator.ranges import OutOfRange, RangeCheck, range_warnings
from tests.synthetic import DYN_DEMO, P_DEMO

SIG = 0.01


def params() -> ActuatorParams:
    return ActuatorParams(InductanceModel(tuple(P_DEMO)), DYN_DEMO,
                          NoiseLevels(inductance_uh=SIG, pressure_mpa=0.001, force_process_n_per_s2=3.0))


def test_the_models_own_readings_are_in_range_and_each_check_fires_on_its_own():
    pr = params()
    chk = RangeCheck(pr)
    lo, hi = pr.ranges.force_n
    plo, phi = pr.ranges.pressure_mpa
    rng = np.random.default_rng(0)
    for _ in range(500):
        f, p = rng.uniform(lo, 0.999 * hi), rng.uniform(plo, phi)
        ell = float(inductance_uh(P_DEMO, f, p))
        assert chk(ell, p, f) == 0
        assert chk(ell + 4 * SIG, p, f) == 0 and chk(ell - 4 * SIG, p, f) == 0  # within 5 σ: never flagged
    p = 0.3
    lmin, lmax = chk.model_range_uh(p)
    assert chk(lmax + 4 * SIG, p, 1.0) == 0 and chk(lmin - 4 * SIG, p, 1.0) == 0
    assert chk(lmax + 6 * SIG, p, 1.0) == OutOfRange.INDUCTANCE
    assert chk(lmin - 6 * SIG, p, 1.0) == OutOfRange.INDUCTANCE
    assert chk(1000 * lmax, p, 1.0) == OutOfRange.INDUCTANCE  # nH read as µH
    assert chk(lmax, phi + 0.05, 1.0) == OutOfRange.PRESSURE  # the model is not judged beyond the range
    assert chk(lmax, phi + 0.005, 1.0) == 0  # within the tolerance (0.01 MPa + 5 σ_P)
    assert chk(lmax, math.nan, 1.0) == OutOfRange.PRESSURE
    assert chk(lmax, p, hi) == OutOfRange.FORCE
    assert chk(1000 * lmax, p, hi) == OutOfRange.INDUCTANCE | OutOfRange.FORCE


def test_masks_agree_with_the_per_sample_check_and_the_swing_gain_is_the_observers():
    from actuator.model import SwingGain

    pr = replace(params(), swing_gain=SwingGain((0.0, 0.3, 0.65), (1.0, 1.3, 1.0)))
    chk = RangeCheck(pr)
    lmax_plain = RangeCheck(params()).model_range_uh(0.3)[1]
    assert chk.model_range_uh(0.3)[1] > lmax_plain + 0.05  # a 30 % larger swing at 0.3 MPa
    rng = np.random.default_rng(1)
    n = 3000
    p = rng.uniform(-0.1, 0.8, n)
    ell = rng.uniform(9.5, 10.8, n)
    f = rng.choice([1.0, pr.ranges.force_n[1]], n)
    m = chk.masks(ell, p, f)
    bits = np.array([chk(float(a), float(b), float(c)) for a, b, c in zip(ell, p, f, strict=True)])
    np.testing.assert_array_equal(m["pressure"], bits & 1 > 0)
    np.testing.assert_array_equal(m["inductance"], bits & 2 > 0)
    np.testing.assert_array_equal(m["force"], bits & 4 > 0)
    assert m["pressure"].any() and m["inductance"].any() and m["force"].any() and (bits == 0).any()


def test_warnings_name_the_check_and_hint_at_units():
    pr = replace(params(), ranges=Ranges((0.0, 4.6), (0.0, 0.65), (60.0, 170.0)))
    chk = RangeCheck(pr)
    f = np.linspace(0.5, 2.0, 400)
    p = np.full(400, 0.3)
    ell = inductance_uh(P_DEMO, f, p)
    assert range_warnings(chk, ell, p, f) == []
    nh = range_warnings(chk, 1000 * ell, p, f)
    assert len(nh) == 1 and "inductance" in nh[0] and "nH instead of uH" in nh[0] and "400 of 400" in nh[0]
    kpa = range_warnings(chk, ell, 1000 * p, f)
    assert len(kpa) == 1 and "pressure outside" in kpa[0] and "kPa, bar or psi" in kpa[0]
    top = range_warnings(chk, ell, p, np.r_[f[:300], np.full(100, 4.6)])
    assert len(top) == 1 and "top of the calibrated range in 100 of 400" in top[0]
    # a few stray samples (under 0.5 %) are not worth a line
    assert range_warnings(chk, np.r_[ell[:-1], 1000.0], p, f) == []


def test_a_time_column_in_other_units_is_named():
    from actuator.ranges import sample_rate_warning

    t = np.arange(2000) / 100.0  # 100 Hz
    assert sample_rate_warning(t, "r.csv") is None
    ms = sample_rate_warning(1000.0 * t, "r.csv")
    assert ms is not None and ms.startswith("r.csv: the samples are 10 s apart (0.1 Hz)") and "in ms" in ms
    minutes = sample_rate_warning(t / 300.0, "r.csv")  # 500 Hz with t_s in minutes: 30 kHz
    assert minutes is not None and "in minutes" in minutes
    jittered = t + np.random.default_rng(0).uniform(0, 0.002, t.size)  # jitter and a gap are fine
    assert sample_rate_warning(np.r_[jittered[:1000], jittered[1000:] + 5.0], "r.csv") is None
    assert sample_rate_warning(np.array([0.0]), "r.csv") is None


def test_unit_warnings_name_each_column_a_unit_factor_off_and_nothing_else():
    from actuator.ranges import unit_warnings

    ok = dict(inductance_uh=np.full(50, 10.0), force_n=np.linspace(0, 4.6, 50), length_mm=np.linspace(100, 170, 50))
    assert unit_warnings("r.csv", **ok) == []
    assert unit_warnings("r.csv") == []  # nothing given, nothing judged
    assert unit_warnings("r.csv", force_n=np.full(5, np.nan), length_mm=np.full(5, np.nan)) == []
    for key, factor, words in (("inductance_uh", 1e3, "in nH"), ("inductance_uh", 1e-3, "in mH or H"),
                               ("force_n", 1e3, "in g or mN"), ("length_mm", 1e-3, "in m or cm"),
                               ("length_mm", 1e3, "in um")):
        w = unit_warnings("r.csv", **dict(ok, **{key: ok[key] * factor}))
        assert len(w) == 1 and words in w[0] and w[0].startswith("r.csv: "), (key, factor, w)


def test_low_rate_note_only_for_a_plausible_rate_below_100_hz():
    from actuator.ranges import low_rate_note

    assert "sampled at 50 Hz" in low_rate_note(np.arange(200) / 50.0, "r.csv")
    assert low_rate_note(np.arange(200) / 100.0, "r.csv") is None
    assert low_rate_note(np.arange(200) / 500.0, "r.csv") is None
    assert low_rate_note(np.arange(200) * 20.0, "r.csv") is None  # ms as s: the unit warning's case, not this
    assert low_rate_note(np.array([0.0]), "r.csv") is None
