"""PNG figures of ``ptca reproduce`` in the layout of the paper's (matplotlib, Agg backend).

Each ``figN(results, path)`` writes one PNG (dpi :data:`DPI`, no timestamp metadata so a rerun with
the same seed gives the same bytes on the same matplotlib) and returns the path.  Long traces are
decimated for drawing only; every metric is computed on all samples in :mod:`.experiments`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["DPI", "fig4", "fig5", "fig6", "fig7", "fig9", "fig10", "fig11", "all_figures"]

DPI = 100
_META = {"Software": None}
_MAX_POINTS = 4000


def _dec(n: int, max_points: int = _MAX_POINTS) -> slice:
    return slice(None, None, max(1, n // max_points))


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata=_META)
    plt.close(fig)
    return path


def _levels_cmap(values):
    vals = sorted(set(values))
    cmap = plt.get_cmap("viridis")
    return {v: cmap(i / max(1, len(vals) - 1)) for i, v in enumerate(vals)}


def _level_index(p: np.ndarray, levels) -> np.ndarray:
    lv = np.asarray(levels, float)
    return np.argmin(np.abs(p[:, None] - lv[None, :]), axis=1)


def fig4(ch: dict, path: Path) -> Path:
    """(a) force–length at constant pressures (isobaric); (b) force–pressure at fixed lengths."""
    rec = ch["recording"]
    iso = ch["isometric"].columns
    levels = sorted({round(float(v), 3) for v in np.unique(np.round(rec.pressure_mpa / 0.05) * 0.05)})
    show = levels[:: max(1, len(levels) // 5)]
    idx = _level_index(rec.pressure_mpa, levels)
    colors = _levels_cmap(show)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for lv in show:
        m = idx == levels.index(lv)
        ax[0].plot(rec.length_mm[m], rec.force_n[m], lw=0.6, color=colors[lv], label=f"{lv:.2f} MPa")
    ax[0].set(xlabel="length x (mm)", ylabel="force F (N)", title="(a) force-length, constant pressure")
    ax[0].legend(fontsize=7)
    x = iso["length_mm"]
    meta = ch["isometric"].meta
    fracs = list(meta["lengths_frac"])
    shown = fracs[:: max(1, len(fracs) // 5)]
    cl = _levels_cmap(shown)
    for fr in shown:
        m = (np.abs(x - fr * meta["x0_mm"]) < 0.5) & np.isfinite(iso["force_N"])
        ax[1].plot(iso["pressure_MPa"][m], iso["force_N"][m], lw=0.6, color=cl[fr], label=f"{100 * fr:.0f} %")
    ax[1].set(xlabel="pressure P (MPa)", ylabel="force F (N)", title="(b) force-pressure, fixed length")
    ax[1].legend(fontsize=7, title="x / x0", title_fontsize=7)
    return _save(fig, path)


def fig5(ch: dict, path: Path) -> Path:
    """Inductance against (a) force, (b) pressure (isometric), (c) length (isobaric)."""
    rec = ch["recording"]
    iso = ch["isometric"].columns
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    d = _dec(rec.n_rows, 8000)
    sc = ax[0].scatter(rec.force_n[d], rec.inductance_uh[d], c=rec.pressure_mpa[d], s=1, cmap="viridis")
    fig.colorbar(sc, ax=ax[0], label="P (MPa)")
    ax[0].set(xlabel="force F (N)", ylabel="inductance L (µH)", title="(a) L vs force")
    di = _dec(iso["t_s"].size, 8000)
    sc = ax[1].scatter(iso["pressure_MPa"][di], iso["inductance_uH"][di], c=iso["length_mm"][di], s=1,
                       cmap="plasma")
    fig.colorbar(sc, ax=ax[1], label="x (mm)")
    ax[1].set(xlabel="pressure P (MPa)", ylabel="inductance L (µH)", title="(b) L vs pressure, isometric")
    sc = ax[2].scatter(rec.length_mm[d], rec.inductance_uh[d], c=rec.pressure_mpa[d], s=1, cmap="viridis")
    fig.colorbar(sc, ax=ax[2], label="P (MPa)")
    ax[2].set(xlabel="length x (mm)", ylabel="inductance L (µH)", title="(c) L vs length, isobaric")
    return _save(fig, path)


def fig6(ch: dict, path: Path) -> Path:
    """Model validation: (a) L–F measured vs model, (b) L–length, (c) L–P (isometric), (d) L(F, P)."""
    rec = ch["recording"]
    model = ch["params"].inductance
    iso = ch["isometric"].columns
    fit = ch["fit"]
    fig = plt.figure(figsize=(10, 8))
    d = _dec(rec.n_rows, 6000)
    lm = model.inductance_uh(rec.force_n, rec.pressure_mpa)
    a = fig.add_subplot(2, 2, 1)
    a.scatter(rec.force_n[d], rec.inductance_uh[d], s=1, c="0.6", label="measured")
    a.scatter(rec.force_n[d], lm[d], s=1, c="C3", label="model")
    a.set(xlabel="force F (N)", ylabel="L (µH)",
          title=f"(a) L-F: R² {fit['r2']:.4f}, RMSE {fit['rmse_uh']:.4f} µH")
    a.legend(fontsize=7, markerscale=6)
    b = fig.add_subplot(2, 2, 2)
    b.scatter(rec.length_mm[d], rec.inductance_uh[d], s=1, c="0.6", label="measured")
    b.scatter(rec.length_mm[d], lm[d], s=1, c="C3", label="model L(F(x), P)")
    b.set(xlabel="length x (mm)", ylabel="L (µH)", title="(b) L-length (loading and unloading)")
    b.legend(fontsize=7, markerscale=6)
    c = fig.add_subplot(2, 2, 3)
    km = np.isfinite(iso["force_N"])
    di = _dec(int(km.sum()), 6000)
    pm, fm, lmeas = iso["pressure_MPa"][km][di], iso["force_N"][km][di], iso["inductance_uH"][km][di]
    c.scatter(pm, lmeas, s=1, c="0.6", label="measured (isometric, held out)")
    c.scatter(pm, model.inductance_uh(fm, pm), s=1, c="C0", label="model")
    c.set(xlabel="pressure P (MPa)", ylabel="L (µH)",
          title=f"(c) L-P: R² {fit['r2_isometric']:.4f} (held out)")
    c.legend(fontsize=7, markerscale=6)
    e = fig.add_subplot(2, 2, 4, projection="3d")
    fg = np.linspace(0.0, float(np.nanmax(rec.force_n)), 40)
    pg = np.linspace(float(np.min(rec.pressure_mpa)), float(np.max(rec.pressure_mpa)), 30)
    ff, pp = np.meshgrid(fg, pg)
    e.plot_surface(ff, pp, model.inductance_uh(ff, pp), cmap="viridis", alpha=0.7, linewidth=0)
    d3 = _dec(rec.n_rows, 1500)
    e.scatter(rec.force_n[d3], rec.pressure_mpa[d3], rec.inductance_uh[d3], s=1, c="k")
    e.set(xlabel="F (N)", ylabel="P (MPa)", zlabel="L (µH)", title="(d) L(F, P)")
    return _save(fig, path)


def fig7(f7: dict, path: Path) -> Path:
    """(a) force measured vs estimated, (b) length, (c) force error, (d) length error."""
    t = f7["t_s"]
    d = _dec(t.size)
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    ax[0, 0].plot(t[d], f7["true_force_n"][d], lw=0.8, label="measured (truth)")
    ax[0, 0].plot(t[d], f7["force_est_n"][d], lw=0.8, label="self-sensed")
    ax[0, 0].set(ylabel="force (N)", title=f"(a) force: RMSE {f7['force']['rmse']:.3f} N")
    ax[0, 0].legend(fontsize=7)
    ax[0, 1].plot(t[d], f7["true_length_mm"][d], lw=0.8, label="measured (truth)")
    ax[0, 1].plot(t[d], f7["length_est_mm"][d], lw=0.8, label="Eq. 1 (linear)")
    ax[0, 1].plot(t[d], f7["length_pi_mm"][d], lw=0.8, label="PI hysteresis model")
    ax[0, 1].set(ylabel="length (mm)", title=f"(b) length: RMSE {f7['length']['rmse']:.2f} mm "
                 f"(PI {f7['length_pi']['rmse']:.2f} mm)")
    ax[0, 1].legend(fontsize=7)
    ax[1, 0].plot(t[d], (f7["force_est_n"] - f7["true_force_n"])[d], lw=0.6, c="C3")
    ax[1, 0].set(xlabel="time (s)", ylabel="force error (N)", title="(c) force estimation error")
    ax[1, 1].plot(t[d], (f7["length_est_mm"] - f7["true_length_mm"])[d], lw=0.6, c="C1", label="Eq. 1")
    ax[1, 1].plot(t[d], (f7["length_pi_mm"] - f7["true_length_mm"])[d], lw=0.6, c="C2", label="PI")
    ax[1, 1].set(xlabel="time (s)", ylabel="length error (mm)", title="(d) length estimation error")
    ax[1, 1].legend(fontsize=7)
    return _save(fig, path)


def _tracking_fig(rows: list[dict], labels, quantity: str, path: Path, errors: bool) -> Path:
    n = len(labels)
    nrow = 2 if (errors or n > 2) else 1
    ncol = 2 if n > 1 else 1
    fig, axs = plt.subplots(nrow, ncol, figsize=(11, 3.4 * nrow), squeeze=False)
    truth_key = "true_force_n" if quantity == "force" else "true_length_mm"
    unit = "N" if quantity == "force" else "mm"
    letters = "abcd"
    for j, label in enumerate(labels):
        sel = [r for r in rows if r["quantity"] == quantity and r["trajectory"] == label]
        ax = axs.flat[j]
        ref = sel[0]["trace"]
        t = ref["t_s"]
        d = _dec(t.size)
        ax.plot(t[d], ref["reference"][d], "k--", lw=1.0, label="reference")
        for r in sel:
            tr = r["trace"]
            ax.plot(tr["t_s"][d], tr[truth_key][d], lw=0.8, label=r["method"])
        ax.axvline(sel[0]["scored_from_s"], color="0.7", lw=0.6)
        ax.set(xlabel="time (s)", ylabel=f"{quantity} ({unit})", title=f"({letters[j]}) {label}")
        ax.legend(fontsize=6)
        if errors:
            ea = axs.flat[j + n]
            for r in sel:
                tr = r["trace"]
                ea.plot(tr["t_s"][d], (tr[truth_key] - tr["reference"])[d], lw=0.6, label=r["method"])
            ea.set(xlabel="time (s)", ylabel=f"error ({unit})", title=f"({letters[j + n]}) error, {label}")
            ea.legend(fontsize=6)
    return _save(fig, path)


def fig9(t1: dict, path: Path) -> Path:
    """Force tracking: sine/triangle at 0.2 and 0.05 Hz (paper's panel order)."""
    labels = ["Sine (0.2 Hz)", "Triangle (0.2 Hz)", "Sine (0.05 Hz)", "Triangle (0.05 Hz)"]
    return _tracking_fig(t1["rows"], labels, "force", path, errors=False)


def fig10(t1: dict, path: Path) -> Path:
    """Length tracking: sine at 0.2 and 0.05 Hz and their errors."""
    return _tracking_fig(t1["rows"], ["Sine (0.2 Hz)", "Sine (0.05 Hz)"], "length", path, errors=True)


def fig11(f11: dict, path: Path) -> Path:
    """(a),(b) self-sensed vs true force; (c),(d) inductance and force."""
    trials = f11["trials"]
    fig, axs = plt.subplots(2, 2, figsize=(11, 6))
    for j, tr in enumerate(trials):
        t = tr["trace"]
        d = _dec(t["t_s"].size)
        ax = axs[0, j]
        ax.plot(t["t_s"][d], t["true_force_n"][d], lw=0.8, label="true force (load cell)")
        ax.plot(t["t_s"][d], t["force_est_n"][d], lw=0.8, label="self-sensed")
        ax.set(xlabel="time (s)", ylabel="force (N)",
               title=f"({'ab'[j]}) trial {tr['name']} ({tr['feedback']} length loop): "
               f"RMSE {tr['force']['rmse']:.3f} N")
        ax.legend(fontsize=7)
        a2 = axs[1, j]
        a2.plot(t["t_s"][d], t["inductance_uh"][d], lw=0.6, c="C2")
        a2.set(xlabel="time (s)", ylabel="inductance (µH)", title=f"({'cd'[j]}) inductance and force")
        a3 = a2.twinx()
        a3.plot(t["t_s"][d], t["true_force_n"][d], lw=0.6, c="C0")
        a3.set_ylabel("force (N)")
    return _save(fig, path)


def all_figures(results: dict, out: Path) -> dict[str, str]:
    """Write every figure into ``out``; returns {figure name: file name}."""
    out = Path(out)
    ch = results["characterisation"]
    made = {
        "fig4": fig4(ch, out / "fig4_characterisation.png"),
        "fig5": fig5(ch, out / "fig5_inductance.png"),
        "fig6": fig6(ch, out / "fig6_model_fit.png"),
        "fig7": fig7(results["fig7"], out / "fig7_estimation.png"),
        "fig9": fig9(results["table1"], out / "fig9_force_tracking.png"),
        "fig10": fig10(results["table1"], out / "fig10_length_tracking.png"),
        "fig11": fig11(results["fig11"], out / "fig11_load_perturbation.png"),
    }
    return {k: Path(v).name for k, v in made.items()}
