"""Synthetic FR-PTCA data for tests of the actuator core, before/besides the simulator.

The parameter vector :data:`P_DEMO` is hand-chosen (not fitted) to give the paper's magnitudes:
a peak of L(F) near 2.2 N at 0 MPa moving to ≈ 2.6 N at 0.65 MPa, an inductance swing of
≈ 0.5 µH, so that a 0.03 µH residual gives R² ≈ 0.96 (paper: R² = 0.9591, RMSE 0.0294 µH).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actuator.model import DynamicModel, inductance_uh

#: λ1 = 0.05 P + 0.60, λ2 = 1, λ3 = 0.10 P − 0.45, λ4 = 1, λ5 = −0.30 P + 10.0  (µH, N, MPa)
P_DEMO = np.array([0.05, 0.60, 0.0, 1.0, 0.10, -0.45, 0.0, 1.0, -0.30, 10.0])
DYN_DEMO = DynamicModel(k_n_per_m=38.6, x0_mm=100.0, c_n_per_mpa=1.631)


@dataclass(frozen=True)
class Trace:
    t_s: np.ndarray
    inductance_uh: np.ndarray  # measured (noisy)
    pressure_mpa: np.ndarray
    force_n: np.ndarray  # truth
    length_mm: np.ndarray  # truth


def _measured(p, force, pressure, rng, noise_uh: float, spike_prob: float, spike_uh: float) -> np.ndarray:
    """The inductance an LDC reads: L(F, P) + white noise + ±spike_uh EMI spikes with prob. spike_prob."""
    ind = inductance_uh(p, force, pressure) + rng.normal(0, noise_uh, force.size)
    if spike_prob > 0:
        spikes = rng.random(force.size) < spike_prob
        ind = ind + spikes * rng.choice([-1.0, 1.0], force.size) * spike_uh
    return ind


def fig7_trace(*, rate_hz: float = 100.0, cycle_s: float = 20.0, levels_mpa=None, noise_uh: float = 0.01,
               spike_prob: float = 0.0, spike_uh: float = 0.3, seed: int = 0, p=P_DEMO) -> Trace:
    """Cyclic stretch x0 → 1.7 x0 → x0 (cosine), pressure stepped after each cycle (paper Fig. 7)."""
    rng = np.random.default_rng(seed)
    levels = np.arange(0.0, 0.651, 0.05) if levels_mpa is None else np.asarray(levels_mpa, float)
    n_cycle = int(round(cycle_s * rate_hz))
    t = np.arange(n_cycle * len(levels)) / rate_hz
    phase = (t % cycle_s) / cycle_s
    x0 = DYN_DEMO.x0_mm
    length = x0 + 0.7 * x0 * 0.5 * (1 - np.cos(2 * np.pi * phase))
    pressure = np.repeat(levels, n_cycle)
    force = np.clip(DYN_DEMO.force_n(length, pressure), 0.0, None)
    return Trace(t, _measured(p, force, pressure, rng, noise_uh, spike_prob, spike_uh), pressure, force, length)


def stage_trace(*, rate_hz: float = 100.0, speed_mm_s: float = 20.0, top_frac: float = 1.7, levels_mpa=None,
                noise_uh: float = 0.01, spike_prob: float = 0.0, spike_uh: float = 0.3, seed: int = 0,
                p=P_DEMO) -> Trace:
    """A linear stage's stretch: x0 → ``top_frac``·x0 → x0 at constant speed with an abrupt reversal at the
    top (the sim's and a real rig's Fig. 7 protocol), pressure stepped after each cycle.  The reversal
    is a manoeuvre a constant-velocity prior cannot follow (the force rate flips sign within a sample)."""
    rng = np.random.default_rng(seed)
    levels = np.arange(0.0, 0.651, 0.05) if levels_mpa is None else np.asarray(levels_mpa, float)
    x0 = DYN_DEMO.x0_mm
    half_s = (top_frac - 1.0) * x0 / speed_mm_s
    n_cycle = int(round(2.0 * half_s * rate_hz))
    t = np.arange(n_cycle * len(levels)) / rate_hz
    tc = t % (2.0 * half_s)
    length = x0 + speed_mm_s * np.where(tc < half_s, tc, 2.0 * half_s - tc)
    pressure = np.repeat(levels, n_cycle)
    force = np.clip(DYN_DEMO.force_n(length, pressure), 0.0, None)
    return Trace(t, _measured(p, force, pressure, rng, noise_uh, spike_prob, spike_uh), pressure, force, length)
