"""Live plots of one actuator: a fixed-size history ring (pure numpy) and its uPlot charts.

The GUI loop samples the latest :class:`ActuatorState` of each actuator once per tick (latest value
wins: at 500 Hz state the plots show every ~20th sample at a 25 Hz GUI rate) into that actuator's
:class:`History`, and pushes the selected actuator's window to three uPlot charts: force (estimate,
setpoint, load cell), inductance (raw, filtered) and pressure (measured, commanded).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from actuator.wire import ActuatorState

__all__ = ["History", "PlotSpec", "PLOTS", "ActuatorPlots", "new_history", "append_state", "finite_series"]


class History:
    """The last ``size`` samples of ``n_columns`` values with their times (a ring, no growth)."""

    def __init__(self, size: int, n_columns: int) -> None:
        if size < 2:
            raise ValueError("history size must be at least 2")
        self.size = size
        self._t = np.zeros(size)
        self._v = np.full((n_columns, size), np.nan)
        self._i = 0
        self.count = 0

    def append(self, t: float, values: list[float] | tuple[float, ...]) -> None:
        self._t[self._i] = t
        self._v[:, self._i] = values
        self._i = (self._i + 1) % self.size
        self.count = min(self.count + 1, self.size)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Times (oldest first) and values (columns × samples) of the filled part."""
        if self.count < self.size:
            return self._t[: self.count].copy(), self._v[:, : self.count].copy()
        order = np.r_[self._i : self.size, 0 : self._i]
        return self._t[order], self._v[:, order]


@dataclass(frozen=True)
class PlotSpec:
    title: str
    unit: str
    series: tuple[tuple[str, str, str], ...]  # (label, state field, colour)


PLOTS: tuple[PlotSpec, ...] = (
    PlotSpec("force", "N", (("estimate", "force_est_n", "#1f77b4"), ("setpoint", "setpoint", "#7f7f7f"),
                            ("load cell", "force_sensor_n", "#2ca02c"))),
    PlotSpec("inductance", "µH", (("raw", "inductance_uh", "#9467bd"),
                                  ("filtered", "inductance_filtered_uh", "#d62728"))),
    PlotSpec("pressure", "MPa", (("measured", "pressure_mpa", "#ff7f0e"),
                                 ("command", "command_mpa", "#8c564b"))),
)
_FIELDS = [f for spec in PLOTS for _, f, _ in spec.series]


def state_values(state: ActuatorState) -> list[float]:
    """The plotted fields of one state, in :data:`PLOTS` order."""
    return [float(getattr(state, f)) for f in _FIELDS]


def new_history(history_s: float, rate_hz: float) -> History:
    """A history sized for ``history_s`` seconds sampled at the GUI rate."""
    return History(max(2, int(math.ceil(history_s * rate_hz)) + 1), len(_FIELDS))


def append_state(history: History, t_s: float, state: ActuatorState) -> None:
    history.append(t_s, state_values(state))


class ActuatorPlots:
    """Three uPlot charts (force, inductance, pressure) in the current GUI container.

    One set serves whichever actuator is selected: every actuator keeps its own :class:`History`
    (cheap numpy), and only the selected one is sent to the browser — a page with 8 actuators does
    not redraw 24 charts several times a second.
    """

    def __init__(self, gui, history_s: float) -> None:  # gui: viser.GuiApi
        self.history_s = history_s
        self.handles = []
        self._shown: list[tuple[bool, ...]] = []
        empty = np.zeros(2)
        for spec in PLOTS:
            shown = (True,) * len(spec.series)
            self._shown.append(shown)
            data = (empty,) + tuple(np.zeros(2) for _ in spec.series)
            self.handles.append(gui.add_uplot(
                data=data, series=_series(spec, shown), title=f"{spec.title} ({spec.unit})",
                scales={"x": {"time": False, "range": (-history_s, 0.0)}},
                legend={"show": True}, height=150, aspect=2.0,
            ))

    def push(self, history: History, now_s: float) -> None:
        """Send ``history``'s window to the browser (x: seconds before now)."""
        if history.count < 2:
            return
        t, v = history.arrays()
        x = t - now_s
        col = 0
        for i, (spec, handle) in enumerate(zip(PLOTS, self.handles, strict=True)):
            n = len(spec.series)
            ys, shown = finite_series([v[col + k] for k in range(n)])
            col += n
            if shown != self._shown[i]:
                self._shown[i] = shown
                handle.series = _series(spec, shown)
            handle.data = (x, *ys)


def _series(spec: PlotSpec, shown: tuple[bool, ...]) -> tuple[dict, ...]:
    out: list[dict] = [{"label": "t (s)"}]
    out += [{"label": f"{lab} ({spec.unit})", "stroke": col, "width": 1.5, "show": on}
            for (lab, _, col), on in zip(spec.series, shown, strict=True)]
    return tuple(out)


def finite_series(ys: list[np.ndarray]) -> tuple[list[np.ndarray], tuple[bool, ...]]:
    """uPlot's auto-range breaks on NaN (viser sends Float64Arrays, so no nulls for gaps): fill
    non-finite samples with the first series (the estimate, drawn under it) and hide a series that has
    no finite sample in the window.  Returns the filled arrays and which series to show."""
    base = ys[0]
    fin0 = np.isfinite(base)
    base = np.where(fin0, base, float(base[fin0].mean()) if fin0.any() else 0.0)
    out, shown = [], []
    for y in ys:
        fin = np.isfinite(y)
        shown.append(bool(fin.any()))
        out.append(y if fin.all() else np.where(fin, y, base))
    return out, tuple(shown)
