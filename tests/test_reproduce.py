"""``ptca reproduce --quick``: a real subprocess writes the report; the numbers are sane."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reproduce") / "tmp"
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "ptca", "reproduce", "--quick", "-o", str(out)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "ptca reproduce [" in proc.stderr  # the progress bar
    return out


def test_readme_has_every_table(quick_report):
    from sim.reproduce.report import load_paper_numbers, tables_markdown  # noqa: F401

    text = (quick_report / "README.md").read_text()
    for heading in ("Characterisation and model fit", "Force and length estimation (Fig. 7)",
                    "Closed-loop tracking (Table I", "Load perturbation (Fig. 11)"):
        assert heading in text
    # Table I: every paper row appears with the paper's number next to ptca's.
    paper = load_paper_numbers()
    for r in paper["table1"]["rows"]:
        assert f"| {r['quantity']}: {r['trajectory']} | {r['method']} |" in text
    assert "| L(F,P) fit R² | 0.9591 |" in text
    assert "| force (Eq. 2-3 + observer) | N | 0.1745 |" in text
    assert "| 0.026 |" in text and "| 0.035 |" in text
    # every image the README links exists
    for name in ("fig4_characterisation", "fig5_inductance", "fig6_model_fit", "fig7_estimation",
                 "fig9_force_tracking", "fig10_length_tracking", "fig11_load_perturbation"):
        assert f"({name}.png)" in text


def test_pngs_are_non_blank_images(quick_report):
    import matplotlib.image as mpimg

    pngs = sorted(quick_report.glob("*.png"))
    assert len(pngs) == 7
    for p in pngs:
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300, p.name
        assert float(np.var(img[..., :3])) > 1e-3, f"{p.name} looks blank"
        assert p.stat().st_size < 600_000, f"{p.name} is too large"


def _numbers(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("improvement_pct",):
                continue
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, float) or obj is None:
        yield obj


def test_every_metric_finite(quick_report):
    res = json.loads((quick_report / "results.json").read_text())
    for section in ("fit", "dynamic", "fig7", "table1", "fig11"):
        vals = list(_numbers(res[section]))
        assert vals, section
        assert all(v is not None and math.isfinite(v) for v in vals), section
    # improvement is defined for every non-open-loop row
    for r in res["table1"]:
        if r["method"] != "Open-Loop":
            assert r["improvement_pct"] is not None and math.isfinite(r["improvement_pct"])


def test_feedback_beats_open_loop_in_force_tracking(quick_report):
    res = json.loads((quick_report / "results.json").read_text())
    rows = [r for r in res["table1"] if r["quantity"] == "force"]
    assert len(rows) == 12
    for r in rows:
        if r["method"] in ("Sensor FB", "Self-Sensing"):
            assert r["improvement_pct"] > 0, r


def test_process_path_rows_agree_with_their_replay(quick_report):
    """--quick runs one row per strategy through `ptca sim rig` + `ptca actuator` over Zenoh."""
    res = json.loads((quick_report / "results.json").read_text())
    pp = res["process_path"]
    assert pp["ok"], pp["note"]
    rows = pp["rows"]
    assert sorted(r["method"] for r in rows) == ["Open-Loop", "Self-Sensing", "Sensor FB"]
    for r in rows:
        m, rp = r["metrics"], r["replay"]
        assert math.isfinite(m["rmse"]) and m["n"] > 500, r["method"]
        # same rig, seed, controller and setpoints: only the path differs (latency, pacing)
        assert abs(m["rmse"] - rp["rmse"]) <= 0.5 * rp["rmse"] + 0.01, (r["method"], m["rmse"], rp["rmse"])
        assert r["samples_lost"] <= 0.05 * r["samples"] and r["truth_missing"] == 0, r
    text = (quick_report / "README.md").read_text()
    assert text.count("**(process path)**") >= 3 + 1
    assert "### Table I through the real processes" in text


def test_fit_quality(quick_report):
    res = json.loads((quick_report / "results.json").read_text())
    assert res["fit"]["r2"] > 0.9
    assert res["fit"]["rmse_uh"] < 0.06


def test_paper_numbers_have_provenance():
    from sim.reproduce.report import load_paper_numbers

    paper = load_paper_numbers()
    for key in ("dynamic_model", "fit", "fig7", "table1", "fig11"):
        assert paper[key]["where"].startswith("Sec."), key
    assert len(paper["table1"]["rows"]) == 18


def test_metrics_helper():
    from sim.reproduce.experiments import metrics

    m = metrics([1.0, 2.0, 3.0], [1.0, 1.0, 5.0])
    assert m["rmse"] == pytest.approx(math.sqrt(5 / 3))
    assert m["mae"] == pytest.approx(1.0)
    assert m["nrmse_pct"] == pytest.approx(100 * math.sqrt(5 / 3) / 4)
    assert math.isnan(metrics([], [])["rmse"])


def test_pi_length_estimator_recovers_a_pi_plant():
    from actuator.hysteresis import PIModel
    from sim.reproduce.length_pi import PILengthEstimator, fit_pi_length

    rng = np.random.default_rng(0)
    truth = PIModel((0.0, 0.2, 0.4, 0.6), (10.0, 4.0, 2.0, 1.0), offset=100.0)
    f = np.concatenate([np.linspace(0.05, a, 200) for a in (1.0, 0.3, 2.0, 0.8, 2.5, 0.1)])
    f = f + 0.001 * rng.standard_normal(f.size)
    p = np.zeros_like(f)
    x = truth.response(f)
    model = fit_pi_length(f, x, p, 1.0, c_grid=(1.0,))
    est = PILengthEstimator(model)
    xe = np.array([est.update(a, b) for a, b in zip(f, p, strict=True)])
    assert np.sqrt(np.mean((xe - x) ** 2)) < 0.3
