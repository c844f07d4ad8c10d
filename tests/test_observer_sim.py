"""The observer on the simulated rig, calibrated the way a user does it (``ptca sim dataset isobaric`` →
``ptca calibrate`` defaults), in a closed loop: regressions found there that synthetic traces did not show."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from actuator.calibration import calibrate
from actuator.recording import read_recording
from sim import datasets
from sim.reproduce import experiments as ex


@pytest.fixture(scope="module")
def cli_params(tmp_path_factory):
    path = os.fspath(tmp_path_factory.mktemp("cal") / "isobaric.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        datasets.write_csv(datasets.isobaric(rate_hz=50.0, seed=0), path)
        return calibrate([read_recording(path)]).params


@pytest.mark.slow
def test_fig11_weight_change_does_not_send_the_estimate_to_the_far_branch(cli_params):
    """Fig. 11's hanging actuator (true force 0.7–1.7 N, well below the peak of L(F) near 2.5 N) with the
    length loop on the laser: at t ≈ 24 s a weight change and the loop's fast pressure transient push the
    estimate into the peak band; the passage check's mirror then ran into the top of Ω_F.  Before
    2026-12-14 a pinned hypothesis was charged 50 nats, but pinning also zeroes its velocity and with it
    its drift cost, while the free primary's had grown past 200 nats in the transient, so the pinned mirror
    won: the estimate sat at 4.85 N for the rest of the run (force RMSE 3.1 N over
    120 s, measured).  A pinned hypothesis now always loses against a free one (RMSE 0.13 N)."""
    s = ex.with_(ex.settings(quick=False, seed=0), fig11_duration_s=30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        trial = ex.fig11(s, cli_params)["trials"][0]
    tr = trial["trace"]
    t, err = tr["t_s"], np.abs(tr["force_est_n"] - tr["true_force_n"])
    assert tr["true_force_n"].max() < 2.0  # the run stays on the informative side of the peak
    # the transient's passage window may report the mirror for a moment (0.2 s at t = 24.1–24.3 s) …
    assert np.mean(err > 1.0) < 0.01
    # … but the estimate must come back, not stay on the far branch
    after = t >= 25.0
    assert after.sum() > 100
    assert err[after].max() < 0.5, f"largest error {err[after].max():.2f} N after 25 s"
