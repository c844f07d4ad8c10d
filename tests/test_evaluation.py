"""actuator.evaluation: error spans and the branch check that ``ptca estimate`` prints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actuator.evaluation import (
    BranchCheck,
    branch_check,
    branch_flip_spans,
    branch_flips,
    peak_forces,
    span_mask,
    spans,
    tracking_metrics,
)
from actuator.observer import lams_function, peak_force_n
from tests.test_observer import demo_params

T = np.arange(0.0, 10.0, 0.01)


def test_spans_drop_short_runs_and_merge_close_ones():
    flag = ((T > 1) & (T < 2)) | ((T > 2.2) & (T < 2.5)) | ((T > 5) & (T < 5.05)) | ((T > 7) & (T < 8))
    got = spans(flag, T)
    assert len(got) == 2  # 1-2 s and 2.2-2.5 s merged (0.2 s apart); 5-5.05 s too short
    assert got[0][0] == pytest.approx(1.01) and got[0][1] == pytest.approx(2.49)
    assert got[1] == (pytest.approx(7.01), pytest.approx(7.99))
    assert spans(flag, T, merge_s=0.1)[1][0] == pytest.approx(2.21)  # no merge across 0.2 s
    assert spans(np.zeros(T.size, bool), T) == []
    m = span_mask(got, T)
    assert m.sum() == 149 + 99 and m[(T > 1.02) & (T < 2.48)].all() and not m[T < 1.0].any()
    with pytest.raises(ValueError, match="same length"):
        spans(flag[:-1], T)


def _triangle(period_s=4.0, top_n=4.0):
    """A force going 0 → top → 0 every period (through a peak at 2 N)."""
    ph = (T % period_s) / period_s
    return top_n * (1.0 - np.abs(2.0 * ph - 1.0))


def test_branch_check_counts_passages_and_one_wrong_span_through_the_band():
    f = _triangle()
    fpk = np.full(T.size, 2.0)
    good = branch_check(T, f + 0.05, f, fpk, margin_n=0.3)
    assert good.spans_s == [] and good.wrong_s == 0.0 and not good.inside.any()
    assert good.passages == 5  # 2.5 strokes through the peak, up and down: 0-4, 4-8, 8-10 s
    # mirror the estimate about the peak while the force goes up through it and back (t 4.5-7.5 s)
    est = f.copy()
    w = (T > 4.5) & (T < 7.5)
    est[w] = 4.0 - f[w]
    bad = branch_check(T, est, f, fpk, margin_n=0.3)
    assert len(bad.spans_s) == 1  # one span, although the force passes the unjudged band twice inside it
    a, b = bad.spans_s[0]
    assert 4.5 < a < 5.0 and 7.0 < b < 7.5
    assert bad.longest == bad.spans_s[0] and bad.wrong_s == pytest.approx(b - a)
    assert bad.inside[(T > 5.0) & (T < 7.0)].all() and not bad.inside[T < 4.4].any()
    assert isinstance(bad, BranchCheck) and bad.margin_n == 0.3


def test_branch_check_ignores_the_band_and_non_finite_samples():
    f = _triangle()
    fpk = np.full(T.size, 2.0)
    est = np.where(np.abs(f - 2.0) < 0.2, 4.0 - f, f)  # wrong only within 0.2 N of the peak
    assert branch_check(T, est, f, fpk, margin_n=0.3).spans_s == []
    assert branch_check(T, est, f, fpk, margin_n=0.0).spans_s != []  # no margin: those are judged
    nan = np.full(T.size, math.nan)
    r = branch_check(T, est, nan, fpk, margin_n=0.3)
    assert r.judged_samples == 0 and r.passages == 0 and r.spans_s == []
    with pytest.raises(ValueError, match="margin_n"):
        branch_check(T, est, f, fpk, margin_n=-1.0)
    with pytest.raises(ValueError, match="same length"):
        branch_check(T, est[:-1], f, fpk, margin_n=0.3)


def test_peak_forces_are_the_observers():
    params = demo_params()
    lams = lams_function(params)
    p = np.array([0.0, 0.2, 0.2, math.nan, 0.65])
    got = peak_forces(params, p)
    for pi, g in zip(p, got, strict=True):
        if math.isnan(pi):
            assert math.isnan(g)
        else:
            assert g == pytest.approx(peak_force_n(*lams(float(pi))[1:4]), abs=1e-12)
    assert np.isnan(peak_forces(params, [math.nan])).all()


def test_tracking_metrics_moved_here():
    ref = np.array([0.0, 1.0, 2.0, 3.0])
    m = tracking_metrics(ref + 0.1, ref)
    assert m["rmse"] == pytest.approx(0.1) and m["nrmse_pct"] == pytest.approx(100 * 0.1 / 3)


def test_branch_flips_count_wrong_runs_away_from_the_peak_and_the_silent_ones():
    """100 Hz, peak at 2 N.  The truth crosses to 3 N and back; the estimate's branch is wrong in three runs:
    5 samples (50 ms) with the truth 1 N past the peak (a flip), 2 samples (20 ms: not longer than min_s) and
    30 samples while the truth is within 0.3 N of the peak (not judged).  The flag covers the first run only
    partly, so it is silent; with the flag on throughout none is."""
    t = np.arange(400) / 100.0
    f = np.concatenate([np.linspace(1.0, 3.0, 200), np.linspace(3.0, 1.0, 200)])
    pk = np.full(t.size, 2.0)
    br = np.where(f < pk, 1, -1)
    far = np.flatnonzero(np.abs(f - 3.0) < 0.05)[:5]  # the truth near 3 N: 1 N past the peak
    br[far] = 1
    near_far = np.flatnonzero(np.abs(f - 1.0) < 0.02)[-2:]  # 2 samples near 1 N
    br[near_far] = -1
    band = np.flatnonzero(np.abs(f - pk) < 0.25)[:30]
    br[band] = -br[band]
    assert branch_flips(t, br, f, pk) == (1, 1)
    unc = np.zeros(t.size, bool)
    unc[far[:2]] = True
    assert branch_flips(t, br, f, pk, unc) == (1, 1)  # partly flagged: the rest is still a run > 20 ms
    unc[far] = True
    assert branch_flips(t, br, f, pk, unc) == (1, 0)
    flips, silent = branch_flip_spans(t, br, f, pk, unc)
    assert flips == [(t[far[0]], t[far[-1]])] and silent == []  # the run itself: its first and last sample
    assert branch_flips(t, br, f, pk, margin_n=2.0) == (0, 0)
    with pytest.raises(ValueError, match="same length"):
        branch_flips(t, br[:-1], f, pk)
    with pytest.raises(ValueError, match="min_s"):
        branch_flips(t, br, f, pk, min_s=-1.0)
