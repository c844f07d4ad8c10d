"""The Markdown report (``README.md``) and the machine-readable ``results.json`` of ``ptca reproduce``.

Every ptca number in the report is formatted from the computed results; the paper's numbers come
from ``paper_numbers.json`` (with their section / figure / table).  Nothing is typed in by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from actuator.calibration import _json_safe

__all__ = ["PAPER_NUMBERS", "load_paper_numbers", "write_report", "summary", "tables_markdown"]

PAPER_NUMBERS = Path(__file__).with_name("paper_numbers.json")


def load_paper_numbers() -> dict:
    return json.loads(PAPER_NUMBERS.read_text())


def _f(v: Any, nd: int = 4, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{nd}f}" + (" %" if pct else "")


def _table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _paper_row(paper: dict, quantity: str, trajectory: str, method: str) -> dict | None:
    for r in paper["table1"]["rows"]:
        if r["quantity"] == quantity and r["trajectory"] == trajectory and r["method"] == method:
            return r
    return None


def tables_markdown(results: dict, paper: dict) -> dict[str, str]:
    """The report's tables, by name (the tests check that each one is in README.md)."""
    ch, f7, t1, f11 = results["characterisation"], results["fig7"], results["table1"], results["fig11"]
    fit, dyn = ch["fit"], ch["dynamic"]
    pf, pd = paper["fit"], paper["dynamic_model"]
    tables = {}
    tables["fit"] = _table(
        ["quantity", "paper", "ptca", "where in the paper"],
        [["L(F,P) fit R²", _f(pf["r2"]), _f(fit["r2"]), pf["where"]],
         ["L(F,P) fit RMSE (µH)", _f(pf["rmse_uh"]), _f(fit["rmse_uh"]), pf["where"]],
         ["held-out R² on the isometric set", "—", _f(fit["r2_isometric"]), "(not in the paper)"],
         ["held-out RMSE on the isometric set (µH)", "—", _f(fit["rmse_isometric_uh"]), "(not in the paper)"],
         ["R² of the sim's true p (model-family ceiling)", "—", _f(fit["r2_true_p"]), "(sim/data/actuator.json)"],
         ["stiffness k (N/m)", _f(pd["k_n_per_m"], 1), _f(dyn["k_n_per_m"], 1), pd["where"]],
         ["pressure coefficient c (N/MPa)", _f(pd["c_n_per_mpa"], 3), _f(dyn["c_n_per_mpa"], 3), pd["where"]],
         ["unloaded length x0 (mm)", "—", _f(dyn["x0_mm"], 1), "(fitted with k, c)"],
         ["Eq. 1 fit R² (force)", "—", _f(dyn["r2"]), "(not in the paper)"]])
    p7 = paper["fig7"]
    rows = []
    for key, label, unit, pk in (("force", "force (Eq. 2-3 + observer)", "N", "force"),
                                 ("length", "length, Eq. 1 (paper's method)", "mm", "length"),
                                 ("length_pi", "length, PI hysteresis model (extra)", "mm", None),
                                 ("length_pi_true_force", "length, PI model fed the true force (extra)", "mm",
                                  None)):
        m = f7[key]
        pp = p7[pk] if pk else {}
        nd = 4 if unit == "N" else 2
        rows.append([label, unit, _f(pp.get("rmse"), nd), _f(m["rmse"], nd), _f(pp.get("mae"), nd),
                     _f(m["mae"], nd), _f(pp.get("nrmse_pct"), 2, True), _f(m["nrmse_pct"], 2, True),
                     _f(m["max_abs"], nd)])
    tables["fig7"] = _table(["estimate", "unit", "paper RMSE", "ptca RMSE", "paper MAE", "ptca MAE",
                             "paper NRMSE", "ptca NRMSE", "ptca max abs"], rows)
    rows = []
    for r in t1["rows"]:
        m = r["metrics"]
        pr = _paper_row(paper, r["quantity"], r["trajectory"], r["method"]) or {}
        nd = 4 if r["quantity"] == "force" else 3
        rows.append([f"{r['quantity']}: {r['trajectory']}", r["method"], _f(pr.get("rmse"), nd), _f(m["rmse"], nd),
                     _f(pr.get("mae"), nd), _f(m["mae"], nd), _f(pr.get("improvement_pct"), 1, True),
                     _f(m["improvement_pct"], 1, True), _f(m["estimate"]["rmse"], nd), r.get("path", "in-process")])
    tables["table1"] = _table(["trajectory", "method", "paper RMSE", "ptca RMSE", "paper MAE", "ptca MAE",
                               "paper Imp.", "ptca Imp.", "ptca estimate RMSE", "path"], rows)
    p11 = paper["fig11"]
    rows = []
    for j, tr in enumerate(f11["trials"]):
        rows.append([f"({'ab'[j]}) length loop on {tr['feedback'].replace('_', '-')}",
                     _f(p11["rmse_n"][j], 3) if j < len(p11["rmse_n"]) else "—", _f(tr["force"]["rmse"], 3),
                     _f(p11["max_abs_below_n"], 2), _f(tr["force"]["max_abs"], 3), _f(tr["length"]["rmse"], 2),
                     str(len(tr["events"]))])
    tables["fig11"] = _table(["trial", "paper force RMSE (N)", "ptca force RMSE (N)", "paper max abs (N)",
                              "ptca max abs (N)", "ptca length RMSE (mm)", "weight changes"], rows)
    pp = results.get("process_path") or {}
    if pp.get("ok"):
        tables["process"] = process_table(pp, t1)
    return tables


def process_table(pp: dict, t1: dict) -> str:
    """The process-path rows next to their in-process replay and the Table I in-process row."""
    rows = []
    for r in pp["rows"]:
        ip = next((x for x in t1["rows"] if x["quantity"] == r["quantity"] and x["trajectory"] == r["trajectory"]
                   and x["method"] == r["method"]), None)
        name = [f"{r['quantity']}: {r['trajectory']}", r["method"]]
        if ip is not None:
            m = ip["metrics"]
            rows.append(name + ["in-process (Table I), paper's per-tick gains", _f(m["rmse"]), _f(m["mae"]),
                                _f(m["estimate"]["rmse"]), "", ""])
        m, mr = r["replay"], r["metrics"]
        rows.append(name + ["in-process replay, the actuator process's gains", _f(m["rmse"]), _f(m["mae"]),
                            _f(m["estimate"]["rmse"]), "", ""])
        d = 100.0 * (mr["rmse"] / m["rmse"] - 1.0) if m["rmse"] > 0 else math.nan
        rows.append(name + ["**(process path)** `ptca sim rig` + `ptca actuator`", _f(mr["rmse"]), _f(mr["mae"]),
                            _f(mr["estimate"]["rmse"]), _f(d, 1, True),
                            f"{r['samples_lost']} / {r['samples']}"])
    return _table(["trajectory", "method", "path", "ptca RMSE (N)", "ptca MAE (N)", "estimate RMSE (N)",
                   "process vs replay RMSE", "samples lost / recorded"], rows)


def _strip_traces(pp):
    if not isinstance(pp, dict) or "rows" not in pp:
        return pp
    return pp | {"rows": [{k: v for k, v in r.items() if k != "trace"} for r in pp["rows"]]}


def summary(results: dict) -> dict:
    """Every metric as plain numbers (``results.json``)."""
    ch, f7, t1, f11 = results["characterisation"], results["fig7"], results["table1"], results["fig11"]
    return {
        "settings": results["settings"],
        "fit": ch["fit"], "dynamic": ch["dynamic"], "p": ch["p"],
        "pi_length_model": ch["pi_model"].to_json_dict(),
        "fig7": {k: f7[k] for k in ("force", "length", "length_pi", "length_pi_true_force", "force_before_peak",
                                    "force_after_peak", "after_peak_fraction", "rejected_fraction")},
        "table1": [{k: r[k] for k in ("quantity", "trajectory", "method", "feedback", "frequency_hz")}
                   | {"path": r.get("path", "in-process"), **{k: v for k, v in r["metrics"].items()}}
                   for r in t1["rows"]],
        "fig11": [{"name": tr["name"], "feedback": tr["feedback"], "force": tr["force"], "length": tr["length"],
                   "weight_changes": len(tr["events"])} for tr in f11["trials"]],
        "process_path": _strip_traces(results.get("process_path")),
    }


def _force_rows(t1: dict, method: str) -> list[dict]:
    return [r for r in t1["rows"] if r["quantity"] == "force" and r["method"] == method]


def _range(vals) -> str:
    vals = [v for v in vals if math.isfinite(v)]
    return f"{min(vals):.1f} % to {max(vals):.1f} %" if vals else "—"


def _process_section(pp: dict | None, tables: dict) -> list[str]:
    if not pp or not pp.get("ok"):
        return []
    rows = pp["rows"]
    worst = max(abs(r["metrics"]["rmse"] / r["replay"]["rmse"] - 1.0) for r in rows if r["replay"]["rmse"] > 0)
    by = {}
    for r in rows:
        by.setdefault(r["method"], []).append(100.0 * (r["metrics"]["rmse"] / r["replay"]["rmse"] - 1.0))
    spread = "; ".join(f"{m} {min(v):+.1f} % to {max(v):+.1f} %" for m, v in by.items())
    ph = rows[0].get("phases_wall_s", {})
    lost = sum(r["samples_lost"] for r in rows)
    frames = sum(r["lost_before"] for r in rows)
    per_rig = list({r["trajectory"]: r for r in rows}.values())  # one sim rig process per trajectory
    misses = sum(r["rig_deadline_misses"] for r in per_rig)
    steps = sum(r["rig_steps"] for r in per_rig)
    return [
        "### Table I through the real processes",
        "",
        "Each trajectory below ran once through the real processes: one `ptca sim rig` (three isometric rigs, the "
        "in-process run's rig settings and seed, `--truth-dir`, "
        f"`--speed {pp['speed']:g}`) and one `ptca actuator --params … --record …` per strategy, the parameter "
        "file written from this run's calibration, Zenoh on a per-run loopback config (multicast off). This "
        "process sent SETPOINT (FORCE, the strategy's feedback, the offset), then after the lead-in one "
        "TRAJECTORY command (shape, frequency, amplitude, offset), waited on the published rig time, stopped "
        "the processes and scored the true force of the truth CSV against the recording's setpoint column, "
        "joined on rig time, from one period after the trajectory started.",
        "",
        "The actuator process does not use the paper's per-tick gains of the in-process Table I rows: "
        "`ptca actuator` runs `ControllerConfig.matched` (the paper's gains rescaled in FORCE mode by "
        "1/(k·1e-3)) and the CLI has no option to change them. So each process row is paired with an "
        "**in-process replay**: the same rig (config, seed) stepped in-process with the node's observer, its "
        "controller configuration, its tick schedule and the recorded setpoint at the recorded rig times. "
        "A process row and its replay differ only by the path (serial framing, pacing on wall time, the "
        "command's latency to the rig); the Table I row is shown for reference (different gains, and the "
        "node's triangle starts at its trough while `actuator.control.Triangle` starts at the offset).",
        "",
        tables["process"],
        "",
        f"Process path against its replay, RMSE: {spread} (largest |difference| {100 * worst:.1f} %). The process "
        "rows are not bit-for-bit repeatable (the command times and latencies vary from run to run, so does "
        "the machine's load); the in-process rows are. Samples lost (gaps in the recorded rig time): "
        f"{lost}. Rig pacing: {misses} of {steps} steps started more than one period late (the sim rig then "
        f"steps back to back to keep rig time on wall time). Wall time of the first trajectory: rig up "
        f"{ph.get('rig_ready', math.nan):.1f} s, actuators connected {ph.get('connected', math.nan):.1f} s, "
        f"setpoints accepted {ph.get('setpoint_ok', math.nan):.1f} s, run done {ph.get('done', math.nan):.1f} s. "
        f"The recordings' `lost_before` column sums to {frames}: it counts every rig frame not seen as a "
        "SAMPLE, i.e. also the rig's ACKs to SET_PRESSURE (20 Hz) and its heartbeats (1 Hz), which share "
        "the rig's sequence counter (docs/protocol.md); the rig time of the recordings has no gap.",
        "",
    ]


def _budget_words() -> str:
    """The simulator's default reading budget in words, from its data files (``sensors.json``, ``actuator.json``)."""
    from sim.physics import load_params

    sp = load_params()
    ldc, a3 = sp.sensors["ldc1614"], sp.inductance.shape_a3
    drift = float(ldc.get("drift_sigma_uh", 0.0))
    return (f"white noise {float(ldc['noise_uh']):g} µH, "
            + (f"drift {drift:g} µH rms" if drift else "no drift") + ", "
            + (f"model-form error × {sp.inductance.model_form:g}" if a3 else "no model-form error"))


def write_report(results: dict, figures: dict[str, str], out: Path, *, command: str) -> Path:
    out = Path(out)
    paper = load_paper_numbers()
    s = results["settings"]
    tables = tables_markdown(results, paper)
    ch, f7, t1 = results["characterisation"], results["fig7"], results["table1"]
    pp = results.get("process_path")
    imp = {m: [r["metrics"]["improvement_pct"] for r in _force_rows(t1, m)] for m in ("Sensor FB", "Self-Sensing")}
    len_rows = {(r["trajectory"], r["method"]): r["metrics"] for r in t1["rows"] if r["quantity"] == "length"}
    pim = ch["pi_model"]
    budget = _budget_words()
    lines = [
        "# `ptca reproduce`: the paper's experiments on the simulated rig",
        "",
        f"Generated by `{command}` (seed {s['seed']}, {'quick' if s['quick'] else 'full'} run). "
        "Regenerate with `ptca reproduce -o docs/reproduction`; `--quick` runs a shorter version (CI).",
        "Every ptca number below is computed by that run; the paper's numbers are read from "
        "`sim/reproduce/paper_numbers.json`, which names the section, figure or table each one comes "
        "from. `results.json` next to this file has every metric in machine-readable form.",
        "",
        "## What is simulated, and what agreement means",
        "",
        "The rig is `sim/`: an FR-PTCA whose force follows a stop-operator (Preisach-type) force-length "
        "hysteresis plus a linear pressure term, whose inductance follows the paper's L(F, P) model plus a "
        "small residual hysteresis (a force lag) (and, off by default, a smooth pressure-dependent model-form "
        "error), an "
        "ITV1050-like valve (dead time, "
        "first-order lag, 10-bit DAC), and LDC1614 / HX711 / laser / stage models with noise, EMI spikes "
        "and drift. Its parameters (`sim/data/actuator.json`, `itv1050.json`, `sensors.json`, each block "
        "with its provenance) were **chosen or tuned so that the sim shows the paper's magnitudes**: the "
        "force law was fitted so that the isobaric protocol gives the paper's k = 38.6 N/m and "
        f"c = 1.631 N/MPa, and the inductance reading's error budget ({budget}) so that the paper's own "
        "method, run by ptca, scores on the simulated Fig. 7 what the paper reports for it (measured over 16 "
        "seeds in docs/sim.md, *The default budget*). "
        "The paper's R² (Sec. IV-B) is of one model fitted to 27 samples of nine initial lengths; the fit "
        "below is of one simulated sample, so it scores higher. "
        "Agreement with the paper's magnitudes therefore comes from those parameters: this report "
        "validates that ptca *implements the method* (calibration, hybrid observer, PID + feedforward "
        "on the paper's protocols) and shows where the implementation and the method fall short on a "
        "known plant; it says nothing about the hardware.",
        "",
        "Ground truth is the sim's true force and length (the paper compares against its load cell, stage "
        "and laser). Everything runs through ptca's own code: `actuator.calibration.calibrate` on the "
        "recording, `actuator.observer.HybridObserver` one sample at a time, and "
        "`actuator.control.Controller` with `ControllerConfig` defaults, i.e. the paper's gains "
        "Kp 0.027, Ki 0.001, Kd 0.003 per tick at 20 Hz of rig time, with Eq. 1 feedforward from the "
        "calibrated dynamic model.",
        "",
        "**Paths.** All experiments run *in-process*: the observer and the controller objects the actuator "
        "process (`actuator/node.py`) uses, stepped against `sim.plant.RigPlant` (no serial, no Zenoh, no "
        "pacing), the controller fed the way the node feeds it (measured value from the estimate / load "
        "cell / laser; fixture length from the stage).",
    ]
    if pp and pp.get("ok"):
        lines.append("Additionally, the Table I force rows were run through the real processes (`ptca sim rig` + "
                     "`ptca actuator` + Zenoh; the table *Table I through the real processes* below, rows marked "
                     f"**(process path)**): {pp['note']}")
    elif pp:
        lines.append(f"The real-process path (`ptca sim rig` + `ptca actuator`) was not run: {pp.get('note', '')}")
    lines += [
        "",
        "## Settings (choices the paper leaves open)",
        "",
        f"* Actuator x0 = {s['x0_mm']:g} mm (the paper's parameters are for the 100 mm sample).",
        f"* Characterisation: isobaric sweeps at {len(s['levels'])} pressure levels "
        f"({min(s['levels']):g}-{max(s['levels']):g} MPa), zero force to 170 % in 2 % steps, "
        f"{s['cal_cycles']} cycle(s), {s['cal_rate_hz']:g} Hz; isometric pressure cycles 0-0.66 MPa in "
        f"0.02 MPa steps, {s['iso_cycles']} cycle(s) per length. Calibration uses the isobaric set's settled "
        "samples (pressure within 4 kPa of a level; the valve's transitions between levels are left out, as "
        "in earlier reports — `ptca calibrate` on the whole set finds the same 14 levels); the isometric set "
        "is held out.",
        f"* Fig. 7: cyclic stretching zero force to 170 % at 10 mm/s, pressure stepped after each cycle, "
        f"{s['fig7_rate_hz']:g} Hz.",
        f"* Table I force tracking (isometric): fixture length {s['force_length_mm']:g} mm, reference "
        f"{s['force_offset_n']:g} ± {s['force_amplitude_n']:g} N (kept below the peak of L(F), where the "
        "inductance is informative). Length tracking (isotonic): hanging mass "
        f"{s['length_mass_kg']:g} kg, reference {s['length_offset_mm']:g} ± {s['length_amplitude_mm']:g} mm; "
        "the feedforward's load is that nominal weight. "
        f"Rig sample rate {s['ctl_rate_hz']:g} Hz, reference held at its offset for {s['lead_in_s']:g} s, then "
        f"{s['periods_fast']:g} periods at 0.2 Hz / {s['periods_slow']:g} at 0.05 Hz; the first period is not "
        "scored. The three methods of one trajectory share the rig seed (same noise).",
        f"* Fig. 11: hanging mass {s['fig11_mass_kg']:g} kg, random extra weights "
        f"{', '.join(f'{w * 1000:g} g' for w in s['fig11_weights_kg'])} put on / taken off at exponential "
        f"intervals (mean 4 s), length regulated at {s['fig11_length_mm']:g} mm for {s['fig11_duration_s']:g} s; "
        "trial (a) closes the length loop on the laser, (b) on the self-sensed length. The first 2 s are not "
        "scored.",
        "",
        "## Characterisation and model fit (Fig. 4, 5, 6)",
        "",
        tables["fit"],
        "",
        f"![Fig. 4]({figures['fig4']})",
        "",
        f"![Fig. 5]({figures['fig5']})",
        "",
        f"![Fig. 6]({figures['fig6']})",
        "",
        "## Force and length estimation (Fig. 7)",
        "",
        tables["fig7"],
        "",
        f"NRMSE = RMSE / range of the true signal (the paper's 0.1745 N / 3.79 % implies a 4.6 N range). "
        f"Force RMSE in each cycle before the true force first reaches the peak of the fitted L(F): "
        f"{_f(f7['force_before_peak']['rmse'])} N; from then to the end of the cycle "
        f"({100 * f7['after_peak_fraction']:.0f} % of the samples): {_f(f7['force_after_peak']['rmse'])} N. "
        "The PI length model (extra row) is "
        f"x = b + Σ w_i play_r_i(F − cP) + a2 u² + a3 u³ with {len(pim.thresholds_n)} plays, identified by "
        f"non-negative least squares on the calibration recording (fit RMSE {pim.rmse_mm:.2f} mm, "
        f"c = {pim.c_n_per_mpa:.3f} N/MPa): `actuator/length.py`, the model `ptca calibrate` stores in the "
        "parameter file's `hysteresis` section and `ptca estimate` uses by default.",
        "",
        f"![Fig. 7]({figures['fig7']})",
        "",
        "## Closed-loop tracking (Table I, Fig. 9, 10)",
        "",
        tables["table1"],
        "",
        "RMSE / MAE of the true force (N) or length (mm) against the reference; Imp. = RMSE reduction over "
        "the open loop of the same trajectory; *estimate RMSE* = the self-sensed value against the truth "
        "in the same run. Force-tracking RMSE reduction over open loop: sensor feedback "
        f"{_range(imp['Sensor FB'])}, self-sensing {_range(imp['Self-Sensing'])} "
        "(paper: 39.3 % to 79.1 % and 42.3 % to 68.1 %).",
        "",
    ]
    ss = [len_rows.get((lab, "Self-Sensing"), {}).get("improvement_pct", math.nan)
          for lab in ("Sine (0.05 Hz)", "Sine (0.2 Hz)")]
    lines += [
        f"Length tracking on the self-sensed length of Eq. 1 changes the open-loop RMSE by {_range(ss)} "
        "(positive = better). "
        "This is structural, not noise: with a constant load W the self-sensed length is "
        "x̂ = x0 + (F̂ − cP)/k with F̂ ≈ W, which is exactly the inverse of the feedforward "
        "P_ff = (W − k(x_ref − x0))/c, so when P = P_ff the loop sees no error whatever the true length; "
        "the feedback can only correct the error of F̂, not the hysteresis of the length. The paper's "
        "51-73 % must come from information Eq. 1 does not carry; the PI length model row shows how much "
        "a hysteresis-aware estimator recovers here.",
        "",
        *(_process_section(pp, tables)),
        f"![Fig. 9]({figures['fig9']})",
        "",
        f"![Fig. 10]({figures['fig10']})",
        "",
        "## Load perturbation (Fig. 11)",
        "",
        tables["fig11"],
        "",
        f"![Fig. 11]({figures['fig11']})",
        "",
        "## Findings for the team",
        "",
    ]
    lines += results.get("findings", [])
    lines += ["", "## Reproduce", "", "```", "ptca reproduce -o docs/reproduction          # full run (this report)",
              "ptca reproduce --quick -o /tmp/reproduce     # CI-sized", "```", ""]
    path = out / "README.md"
    path.write_text("\n".join(lines))
    (out / "results.json").write_text(json.dumps(_json_safe(summary(results)), indent=1) + "\n")
    return path
