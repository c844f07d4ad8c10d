"""Paper-protocol data sets: the CSV contract, determinism, and what each protocol must show."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from ptca.cli import main
from sim.datasets import COLUMNS, fig7, fig11, isobaric, isometric

STANDARD = ("t_s", "inductance_uH", "pressure_MPa", "force_N", "length_mm")


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) if v else np.nan for v in r] for r in rows[1:]])


@pytest.mark.parametrize("name", ["isobaric", "isometric", "fig7", "fig11"])
def test_cli_writes_the_csv_contract(tmp_path, name):
    out = tmp_path / f"{name}.csv"
    assert main(["sim", "dataset", name, "-o", str(out), "--rate-hz", "5", "--seed", "2", "--quiet"]) == 0
    header, data = _read(out)
    assert tuple(header[:5]) == STANDARD
    assert tuple(header) == COLUMNS
    t = data[:, 0]
    assert np.all(np.diff(t) > 0)
    assert np.all(np.isfinite(data[:, 1:3]))  # inductance, pressure required
    assert np.all(data[:, header.index("true_force_N")] >= 0)
    try:
        from actuator.recording import read_recording
    except ImportError:  # the reader is another engineer's; the contract is checked above anyway
        return
    rec = read_recording(out)
    assert rec.n_rows == len(t) and rec.has_force and rec.has_length
    assert "true_length_mm" in rec.extra


def test_same_seed_same_file(tmp_path):
    a, b, c = (tmp_path / f"{n}.csv" for n in "abc")
    for path, seed in ((a, "1"), (b, "1"), (c, "2")):
        main(["sim", "dataset", "fig7", "-o", str(path), "--rate-hz", "10", "--seed", seed, "--quiet"])
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_cli_rejects_bad_options(tmp_path, capsys):
    assert main(["sim", "dataset", "fig7", "-o", str(tmp_path / "x.csv"), "--x0-mm", "-5"]) == 2
    assert "--x0-mm" in capsys.readouterr().err
    assert main(["sim", "dataset", "fig7", "-o", str(tmp_path / "x.csv"), "--continuous"]) == 2
    assert main(["sim", "dataset", "fig7", "-o", str(tmp_path / "no" / "x.csv"), "--quiet",
                 "--rate-hz", "2"]) == 2
    capsys.readouterr()
    assert main(["sim", "dataset", "fig7", "-o", str(tmp_path / "x.csv"), "--rig", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown rig 'nope'" in err and "late-peak" in err and not (tmp_path / "x.csv").exists()


def test_cli_rig_sets_the_actuator_and_its_length(tmp_path):
    """``--rig late-peak``: the family's 90 mm actuator (its stroke tops at 170 % of 90 mm) with its own L(F, P);
    ``--x0-mm`` still wins over the rig's length."""
    out = tmp_path / "lp.csv"
    args = ["sim", "dataset", "fig7", "--rig", "late-peak", "--rate-hz", "5", "--quiet", "-o"]
    assert main([*args, str(out)]) == 0
    _, data = _read(out)
    assert abs(np.nanmax(data[:, COLUMNS.index("true_length_mm")]) - 1.7 * 90.0) < 1.0
    assert main([*args, str(tmp_path / "lp120.csv"), "--x0-mm", "120"]) == 0
    _, d120 = _read(tmp_path / "lp120.csv")
    assert abs(np.nanmax(d120[:, COLUMNS.index("true_length_mm")]) - 1.7 * 120.0) < 1.0
    ref = tmp_path / "shipped.csv"
    assert main(["sim", "dataset", "fig7", "--rate-hz", "5", "--quiet", "--x0-mm", "120", "-o", str(ref)]) == 0
    _, d_ref = _read(ref)
    n = min(len(d_ref), len(d120))  # the same stage and force, another inductance
    assert not np.allclose(d_ref[:n, 1], d120[:n, 1])


def test_model_form_scales_the_error_the_papers_model_cannot_follow(tmp_path, capsys):
    """``--model-form 0`` (the default) makes the paper's L(F, P) exact for the simulated sample (the same noise
    otherwise): the reading then differs from ``--model-form 1``'s only by the model-form error, which is zero at
    0 and 0.65 MPa and largest in between (sim/physics.py)."""
    from sim.physics import load_params
    from sim.plant import RigConfig, RigPlant

    amplitude = load_params().inductance.shape_cubic
    assert amplitude > 0 and load_params().inductance.shape_a3 == 0.0  # the default sample: none
    assert RigPlant(RigConfig()).params.inductance.shape_a3 == 0.0
    assert RigPlant(RigConfig(model_form=0.0)).params.inductance.shape_a3 == 0.0
    assert RigPlant(RigConfig(model_form=0.5)).params.inductance.shape_a3 == pytest.approx(0.5 * amplitude)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["sim", "dataset", "fig7", "-o", str(a), "--rate-hz", "10", "--quiet", "--model-form", "1"]) == 0
    assert main(["sim", "dataset", "fig7", "-o", str(b), "--rate-hz", "10", "--quiet", "--model-form", "0"]) == 0
    (ha, da), (_, db) = _read(a), _read(b)
    p, la, lb = da[:, ha.index("pressure_MPa")], da[:, ha.index("inductance_uH")], db[:, ha.index("inductance_uH")]
    np.testing.assert_array_equal(da[:, ha.index("true_force_N")], db[:, ha.index("true_force_N")])
    mid = (p > 0.1) & (p < 0.55)
    assert np.max(np.abs(la - lb)[mid]) > 0.01  # µH: the error the swing gain exists for
    assert np.max(np.abs(la - lb)[p < 0.005]) < 1e-6  # none at 0 MPa
    for bad, says in (("-1", ">= 0"), ("nan", ">= 0"), ("5", "shape_cubic")):
        assert main(["sim", "dataset", "fig7", "-o", str(tmp_path / "x.csv"), "--model-form", bad]) == 2
        assert says in capsys.readouterr().err
    with pytest.raises(ValueError, match="model_form"):
        RigConfig(model_form=-0.1)
    with pytest.raises(ValueError, match="rig a1: model_form 5"):
        RigPlant(RigConfig(model_form=5.0))


def test_isobaric_protocol_shape():
    ds = isobaric(rate_hz=10.0)
    c = ds.columns
    levels = np.unique(np.round(c["true_pressure_MPa"][c["true_pressure_MPa"] > 0.049], 2))
    assert len(levels) >= 13  # 0.05 … 0.65 (0 is there too)
    assert c["length_mm"].max() == pytest.approx(170.0, abs=0.1)
    # 2 % steps: the stage dwells on a 2 mm grid (relative to each level's start).
    assert np.nanmax(c["force_N"]) == pytest.approx(4.6, abs=0.15)


def test_isometric_force_linear_in_pressure():
    ds = isometric(rate_hz=10.0, lengths_frac=[1.3], cycles=2)
    c = ds.columns
    m = np.isclose(c["true_length_mm"], 130.0)
    f, pr = c["true_force_N"][m], c["true_pressure_MPa"][m]
    coef = np.polyfit(pr, f, 1)
    resid = f - np.polyval(coef, pr)
    assert np.max(np.abs(resid)) < 1e-6  # linear, no pressure hysteresis (Fig. 4b)
    assert c["true_pressure_MPa"].max() == pytest.approx(0.66, abs=0.01)


def test_fig7_continuous_cycles_and_steps():
    ds = fig7(rate_hz=10.0)
    c = ds.columns
    x = c["true_length_mm"]
    assert x.max() == pytest.approx(170.0) and np.all(np.abs(np.diff(x)) <= 10.0 / 10.0 + 1e-9)
    p = c["true_pressure_MPa"]
    assert p[-1] == pytest.approx(0.65, abs=0.01) and p[0] == 0.0


def test_fig11_weights_change_the_force():
    ds = fig11(rate_hz=20.0, duration_s=60.0, seed=3)
    assert len(ds.meta["events"]) >= 3
    f = ds.columns["true_force_N"]
    assert f.max() - f.min() > 0.15  # at least one 20 g weight (0.2 N) went on or off


def test_rig_family_actuators_differ_where_the_file_says():
    """``sim/data/rig_family.json``: every rig loads, and a data set made with one rig's ``inductance_p`` has its
    true L(F) peak where that vector puts it (the late-peak rig's at 0 MPa near 2.8 N against the shipped 2.2 N)."""
    from sim.physics import RigVariant, load_rig_family

    fam = load_rig_family()
    assert {"shipped", "late-peak", "early-peak"} <= set(fam)
    assert all(80.0 <= r.x0_mm <= 160.0 for r in fam.values())  # the paper's lengths (Sec. III-A)
    peaks = {}
    for name in ("shipped", "late-peak", "early-peak"):
        r = fam[name]
        c = fig7(x0_mm=r.x0_mm, rate_hz=20.0, levels_mpa=[0.0], ldc={"noise_uh": 1e-6, "drift_sigma_uh": 0.0},
                 model_form=0.0, inductance_p=r.inductance_p).columns
        f, ind = c["true_force_N"], c["inductance_uH"]
        peaks[name] = float(f[np.argmax(ind)])
    assert abs(peaks["shipped"] - 2.22) < 0.15 and abs(peaks["late-peak"] - 2.78) < 0.15, peaks
    assert abs(peaks["early-peak"] - 1.82) < 0.15, peaks
    with pytest.raises(ValueError, match="inductance_p"):
        RigVariant("bad", 100.0, (1.0,) * 9)
    with pytest.raises(ValueError, match="x0_mm"):
        RigVariant("bad", -1.0, (1.0,) * 10)
