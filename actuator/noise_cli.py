"""``ptca noise``: the inductance reading's white noise, drift and EMI spikes from a recording at rest.

The budget file it writes (``-o BUDGET.json``) is read by ``ptca sim dataset --ldc BUDGET.json``, so that the
simulated protocols can be run with a real rig's measured reading errors (docs/calibration.md, "Measuring
the reading's noise and drift").  Only argparse at module level; bad input is a one-line
:class:`actuator.errors.PtcaError`.
"""

from __future__ import annotations

import argparse
import json
import math
import os

__all__ = ["register", "BUDGET_FORMAT", "BUDGET_VERSION", "read_budget"]

BUDGET_FORMAT = "ptca-ldc-budget"
BUDGET_VERSION = 1
#: the keys of a budget's ``ldc1614`` block and their allowed ranges (µH, s, per sample)
_LDC_KEYS = {"noise_uh": (0.0, 1.0), "drift_sigma_uh": (0.0, 1.0), "drift_tau_s": (1e-3, 1e7),
             "spike_prob": (0.0, 0.1), "spike_uh": (0.0, 10.0)}
#: spreads beyond which a recording is not "at rest" (1st–99th percentile)
_REST = {"pressure_mpa": (0.01, "MPa"), "force_n": (0.1, "N"), "length_mm": (1.0, "mm")}

_EPILOG = """\
how to record: hold the actuator at one length and one pressure (a fixed stage, or a hanging mass that
does not move) and record a few minutes with the rig's usual wiring; 10 minutes at 50-100 Hz resolve a
drift with a correlation time of a minute.  Columns t_s and inductance_uH are needed (pressure_MPa,
force_N, length_mm are used to check the actuator was at rest).
method: EMI spikes (> 8 robust sigma from an 11-sample running median) counted and removed; overlapping
Allan deviation (allantools); white noise + Ornstein-Uhlenbeck drift fitted to it (actuator/noise.py).
examples:
  ptca noise rest.csv
  ptca noise rest.csv --params params.json -o budget.json
  ptca sim dataset fig7 --ldc budget.json -o fig7_my_rig.csv
"""


def read_budget(path: str) -> dict:
    """The ``ldc1614`` block of a budget file, validated; raises :class:`InputError` naming the file."""
    from actuator.errors import InputError

    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except OSError as exc:
        raise InputError(f"cannot read budget file: {exc.strerror or exc}", path=path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not a JSON file: {exc}", path=path) from None
    if not isinstance(doc, dict) or doc.get("format") != BUDGET_FORMAT:
        raise InputError(f"not a {BUDGET_FORMAT} file (write one with ptca noise REC.csv -o FILE)", path=path)
    if doc.get("version") != BUDGET_VERSION:
        raise InputError(f"budget file version {doc.get('version')!r}; this ptca reads version {BUDGET_VERSION}",
                         path=path)
    block = doc.get("ldc1614")
    if not isinstance(block, dict):
        raise InputError("key 'ldc1614' missing or not a table", path=path)
    out = {}
    for k, (lo, hi) in _LDC_KEYS.items():
        v = block.get(k)
        if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and lo <= v <= hi):
            raise InputError(f"key 'ldc1614.{k}': must be a number in [{lo:g}, {hi:g}], got {v!r}", path=path)
        out[k] = float(v)
    return out


def _spread(a):
    import numpy as np

    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    if a.size < 2:
        return None
    lo, hi = np.percentile(a, [1, 99])
    return float(np.median(a)), float(hi - lo)


def peak_depth(params, pressure_mpa: float, drift_uh: float) -> tuple[float, float, float]:
    """What a reading offset of ``drift_uh`` below the model's peak means in force, at ``pressure_mpa``:
    (the peak's force F_pk N, the curvature κ = −∂²L/∂F² there µH/N², the depth δ = √(2 d/κ) N of a turnaround
    below the peak that reads like a crossing offset by d — docs/observer.md).  The observer's own λ(P) (with
    the swing gain when the file has one), peak and analytic second derivative.  NaN where the peak lies
    outside the calibrated force range."""
    from actuator.observer import _ind3, lams_function, peak_force_n

    lam = lams_function(params)(float(pressure_mpa))
    fpk = peak_force_n(*lam[1:4])
    lo, hi = params.ranges.force_n
    if not lo < fpk < hi:
        return math.nan, math.nan, math.nan
    kappa = -_ind3(fpk, *lam)[2]
    if not kappa > 0.0:
        return fpk, math.nan, math.nan
    return fpk, kappa, math.sqrt(2.0 * max(drift_uh, 0.0) / kappa)


#: the resting white noise and the calibration's agree when their ratio is within this factor either way (the
#: second-difference estimate is within ±5 % on 20 000 samples; wiring or LDC settings change it by far more)
_WHITE_SAME = 1.3


def _cmd_noise(args: argparse.Namespace) -> int:
    from actuator.errors import InputError
    from actuator.noise import filtered_noise_uh, measure_noise
    from actuator.offline_cli import _check_output
    from actuator.recording import read_recording

    if args.output:
        _check_output(args.output, [args.recording] + ([args.params] if args.params else []))
    params = None
    if args.params:
        from actuator.params import ActuatorParams

        params = ActuatorParams.load(args.params)
    rec = read_recording(args.recording)
    try:
        nb = measure_noise(rec.t_s, rec.inductance_uh)
    except ValueError as exc:
        raise InputError(str(exc), path=args.recording) from None
    lines = [f"noise of {rec.path}: {nb.n_samples} samples, {nb.duration_s:.1f} s at {nb.rate_hz:.1f} Hz"]
    moving = []
    rest = []
    for name, (limit, unit) in _REST.items():
        s = _spread(getattr(rec, name))
        if s is None:
            continue
        rest.append(f"{name.split('_')[0]} {s[0]:.4g} {unit} (spread {s[1]:.3g})")
        if s[1] > limit:
            moving.append(f"{name.split('_')[0]} spreads {s[1]:.3g} {unit} (> {limit:g})")
    if rest:
        lines.append("  held at: " + ", ".join(rest))
    f10 = filtered_noise_uh(nb.white_uh, nb.rate_hz, args.cutoff)
    lines.append(f"  white noise   {nb.white_uh:.4f} uH rms per sample ({f10:.4f} uH after the observer's "
                 f"{args.cutoff:g} Hz low-pass)")
    if nb.drift_tau_identified:
        lines.append(f"  drift         {nb.drift_uh:.4f} uH rms, correlation time {nb.drift_tau_s:.1f} s "
                     "(Ornstein-Uhlenbeck fit to the Allan deviation)")
    else:
        lines.append(f"  drift         at least {nb.drift_uh:.4f} uH rms, slower than this recording can resolve "
                     f"(fitted correlation time {nb.drift_tau_s:.0f} s against {nb.duration_s:.0f} s recorded: "
                     "record longer)")
    lines.append(f"  EMI spikes    {nb.spikes} ({nb.spike_prob:.1e} per sample"
                 + (f", median size {nb.spike_uh:.3f} uH)" if nb.spikes else ")"))
    lines.append("  Allan deviation, tau s:  " + " ".join(f"{t:8.3g}" for t in nb.taus_s))
    lines.append("                  uH:      " + " ".join(f"{a:8.2g}" for a in nb.adev_uh))
    lines.append("                  fit uH:  " + " ".join(f"{a:8.2g}" for a in nb.adev_fit_uh))
    if params is not None:
        res = params.noise.inductance_uh
        ratio = nb.white_uh / res
        text = (f"white noise is {100.0 * ratio:.0f} % of it, the rest is model error and drift" if ratio <= 1.0 else
                "this reading is noisier than the one the file was calibrated on (re-calibrate with this wiring: "
                "the observer's inductance noise comes from the calibration)")
        lines.append(f"  the parameter file's inductance noise (its calibration residual): {res:.4f} uH; {text}")
        cal_w = params.noise.inductance_white_uh
        if cal_w is not None:
            k = nb.white_uh / cal_w
            same = 1.0 / _WHITE_SAME <= k <= _WHITE_SAME
            lines.append(f"  the calibration recording's own white noise: {cal_w:.4f} uH; this one's is {k:.2f} x that"
                         + (" (the same wiring and LDC settings, as far as the noise tells)" if same else
                            " (another wiring, LDC setting or rig than the calibration's? the observer's noise "
                            "levels come from the calibration: re-calibrate on this set-up)"))
        ps = _spread(rec.pressure_mpa)
        p_at = ps[0] if ps is not None else 0.0
        fpk, kappa, depth = peak_depth(params, p_at, nb.drift_uh)
        if math.isfinite(depth):
            lines.append(f"  at the peak of L(F) ({fpk:.2f} N at {p_at:.3g} MPa, curvature {kappa:.3g} uH/N^2): "
                         f"a reading {nb.drift_uh:.4f} uH low (one drift sigma) looks like a turnaround {depth:.2f} N "
                         "below the peak; such passages are decided by the force's acceleration prior alone")
    lines.append("  what it means for passing the peak of L(F): docs/observer.md, 'Which error budget each observer "
                 f"survives'; to rerun the simulated Fig. 7 at it: bench/bench_observer_budget_map.py --noise "
                 f"{nb.white_uh:.4f} --drift {nb.drift_uh:.4f}")
    if moving:
        lines.append("  warning: not at rest (" + "; ".join(moving) + "): the figures include the actuator's own "
                     "motion")
    if args.output:
        doc = {"format": BUDGET_FORMAT, "version": BUDGET_VERSION, "ldc1614": nb.ldc_block(),
               "source": {"path": os.path.abspath(rec.path), "sha256": rec.sha256, "samples": nb.n_samples,
                          "duration_s": round(nb.duration_s, 6), "rate_hz": round(nb.rate_hz, 6),
                          "drift_tau_identified": nb.drift_tau_identified,
                          "at_rest": not moving},
               "provenance": "measured by ptca noise (actuator/noise.py): spikes beyond 8 robust sigma removed, "
                             "overlapping Allan deviation (allantools), white noise + Ornstein-Uhlenbeck drift "
                             "fitted to it; keys as in sim/data/sensors.json 'ldc1614'"}
        tmp = f"{args.output}.tmp{os.getpid()}"
        try:
            with open(tmp, "w", encoding="utf-8") as fh:
                json.dump(doc, fh, indent=2)
                fh.write("\n")
            os.replace(tmp, args.output)
        except OSError as exc:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise InputError(f"cannot write budget file: {exc.strerror or exc}", path=args.output) from None
        lines.append(f"  -> {args.output} (for ptca sim dataset --ldc {args.output})")
    if not args.quiet:
        print("\n".join(lines))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``noise`` to ``ptca``."""
    from actuator.offline_cli import _positive_float, _wrap

    p = subparsers.add_parser(
        "noise", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_EPILOG,
        help="measure the inductance reading's noise, drift and EMI spikes from a recording at rest",
        description=_wrap("Measure the error budget of the inductance reading from a recording with the "
                          "actuator at rest: white noise per sample, slow drift (rms and correlation time) and "
                          "EMI spikes. These decide how reliably the observer passes the peak of L(F); "
                          "with -o the budget is written for the simulator (ptca sim dataset --ldc)."))
    p.add_argument("recording", metavar="REST.csv", help="recording at rest (t_s, inductance_uH, ...)")
    p.add_argument("--params", metavar="PARAMS.json", default=None,
                   help="also compare with this parameter file's inductance noise (its calibration residual)")
    p.add_argument("-o", "--output", metavar="BUDGET.json", default=None,
                   help="write the budget (the simulator's ldc1614 keys) to this JSON file")
    p.add_argument("--cutoff", type=_positive_float, default=10.0, metavar="HZ",
                   help="the observer's low-pass cutoff, for the filtered noise figure (default: %(default)s)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_cmd_noise)
