"""A simulated rig = actuator + valve + fixture + sensors, stepped at a fixed sample rate.

:class:`RigPlant` is one rig; :class:`PlantGroup` steps several side by side and couples their
inductance sensors through a crosstalk (mutual-inductance) matrix ``M`` (n×n, zero diagonal)::

    L_meas,i = L_true,i + Σ_j M_ij · (L_true,j − L_rest,j)

``L_rest`` is the inductance of the unloaded, unpressurised actuator (F = 0, P = 0), so the coupling
is zero when the neighbours rest and the matrix is dimensionless.

Ground truth (``true_*`` in :class:`Reading`) is produced next to the measurements for tests and
recordings; nothing on the estimator's path (the serial frames) carries it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from sim.fixtures import Isotonic, Stage, Tendon
from sim.physics import Actuator, SimParams, Valve, load_params
from sim.sensors import HX711, LDC1614, Laser, NoiseStream, PressureSensor

__all__ = ["FIXTURES", "RigConfig", "Reading", "RigPlant", "PlantGroup"]

#: ``tendon``: the length is set externally (the robot plant, :mod:`sim.robot_plant`); alone it is fixed.
FIXTURES = ("isometric", "isobaric", "isotonic", "tendon")


@dataclass(frozen=True)
class RigConfig:
    """One simulated rig.  ``sensors`` switches: ldc, loadcell, laser, pressure (bools);
    ``loadcell_sps`` 10 or 80.  ``length_mm``: fixed (isometric) / initial (isobaric) length,
    default x0; for isotonic the start is the equilibrium with the mass unless given."""

    id: str = "a1"
    fixture: str = "isobaric"
    x0_mm: float = 100.0
    length_mm: float | None = None
    sample_rate_hz: float = 500.0
    seed: int = 0
    ldc: bool = True
    loadcell: bool = True
    loadcell_sps: float | None = None
    laser: bool | None = None  # default: True for isotonic, else False
    pressure_sensor: bool = True
    mass_kg: float | None = None
    perturb: bool = False
    pressure_limit_mpa: float = 0.8
    inductance_p: tuple[float, ...] | None = None
    inductance_on_rig: bool = False
    ldc_noise_uh: float | None = None
    ldc_spike_prob: float | None = None
    ldc_spike_uh: float | None = None
    ldc_drift_uh: float | None = None
    ldc_drift_tau_s: float | None = None
    #: scale of the model-form error (``actuator.json`` ``inductance.shape_cubic`` × this; 0 = none, the paper's
    #: L(F, P) exact; 1 = the amplitude tuned to the paper's pooled R²; None = the file's ``model_form``, 0)
    model_form: float | None = None
    params_dir: str | None = None

    def __post_init__(self) -> None:
        if self.fixture not in FIXTURES:
            raise ValueError(f"rig {self.id}: fixture must be one of {FIXTURES}, got {self.fixture!r}")
        if not self.x0_mm > 0:
            raise ValueError(f"rig {self.id}: x0_mm must be > 0")
        if not 1 <= self.sample_rate_hz <= 5000:
            raise ValueError(f"rig {self.id}: sample_rate_hz must be in 1..5000")
        if not 0 < self.pressure_limit_mpa <= 0.9:
            raise ValueError(f"rig {self.id}: pressure_limit_mpa must be in (0, 0.9]")
        if self.inductance_p is not None and len(self.inductance_p) != 10:
            raise ValueError(f"rig {self.id}: inductance_p needs 10 values")
        for name in ("ldc_noise_uh", "ldc_spike_uh", "ldc_drift_uh"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"rig {self.id}: {name} must be a finite number >= 0, got {v}")
        if self.ldc_spike_prob is not None and not 0 <= self.ldc_spike_prob <= 1:
            raise ValueError(f"rig {self.id}: ldc_spike_prob must be in [0, 1], got {self.ldc_spike_prob}")
        if self.ldc_drift_tau_s is not None and not (math.isfinite(self.ldc_drift_tau_s) and self.ldc_drift_tau_s > 0):
            raise ValueError(f"rig {self.id}: ldc_drift_tau_s must be a finite number > 0, got {self.ldc_drift_tau_s}")
        if self.model_form is not None and not (math.isfinite(self.model_form) and self.model_form >= 0):
            raise ValueError(f"rig {self.id}: model_form must be a finite number >= 0, got {self.model_form}")

    @classmethod
    def from_dict(cls, d: dict) -> RigConfig:
        """From a config-file table; ``sensors`` may be a list of names or a table of switches."""
        d = dict(d)
        sensors = d.pop("sensors", None)
        if sensors is not None:
            names = set(sensors) if isinstance(sensors, list | tuple) else {
                k for k, v in sensors.items() if v}
            unknown = names - {"ldc", "loadcell", "laser", "pressure"}
            if unknown:
                raise ValueError(f"unknown sensors {sorted(unknown)}")
            d.update(ldc="ldc" in names, loadcell="loadcell" in names, laser="laser" in names,
                     pressure_sensor="pressure" in names)
            if isinstance(sensors, dict) and isinstance(sensors.get("loadcell"), int | float) \
                    and not isinstance(sensors.get("loadcell"), bool):
                d["loadcell_sps"] = float(sensors["loadcell"])
        if "inductance_p" in d and d["inductance_p"] is not None:
            d["inductance_p"] = tuple(float(v) for v in d["inductance_p"])
        known = set(cls.__dataclass_fields__)
        extra = set(d) - known
        if extra:
            raise ValueError(f"rig config: unknown keys {sorted(extra)}")
        return cls(**d)

    @property
    def has_laser(self) -> bool:
        return self.fixture == "isotonic" if self.laser is None else bool(self.laser)


class Reading:
    """One sample of one rig: measurements (NaN when a sensor is absent) and ground truth."""

    __slots__ = ("t_s", "ldc_code", "inductance_uh", "pressure_mpa", "pressure_setpoint_mpa",
                 "force_n", "length_mm", "true_force_n", "true_length_mm", "true_pressure_mpa",
                 "true_inductance_uh", "sensed_inductance_uh", "spike")

    def __init__(self, **kw) -> None:
        for k in self.__slots__:
            setattr(self, k, kw.get(k, math.nan))

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__}

    def __repr__(self) -> str:  # noqa: D105
        return "Reading(" + ", ".join(f"{k}={getattr(self, k)!r}" for k in self.__slots__) + ")"


_NAN = math.nan


def _new_reading() -> Reading:
    """A bare instance (no per-slot defaults): :meth:`RigPlant.measure` sets every slot."""
    return Reading.__new__(Reading)


class RigPlant:
    """Physics and sensors of one rig.  ``step()`` advances one sample period and returns a
    :class:`Reading`; commands: :meth:`set_pressure`, :meth:`vent`, :meth:`set_stage`."""

    def __init__(self, cfg: RigConfig, params: SimParams | None = None) -> None:
        self.cfg = cfg
        if params is None:
            params = load_params(cfg.params_dir)
        if cfg.inductance_p is not None:
            params = params.with_inductance_p(cfg.inductance_p)
        if cfg.model_form is not None:
            params = params.with_model_form(cfg.model_form, rig=cfg.id)
        self.params = params
        self.dt_s = 1.0 / cfg.sample_rate_hz
        self.rng = np.random.default_rng(cfg.seed)
        s = params.sensors
        # Separate streams so switching one sensor off does not change the others' noise.
        seeds = self.rng.integers(0, 2**63 - 1, size=5)
        streams = [NoiseStream(np.random.default_rng(int(v))) for v in seeds]
        x0 = cfg.x0_mm
        self.actuator = Actuator(params.force, params.inductance, x0_mm=x0)
        self.valve = Valve(params.valve, self.dt_s)
        stage_cfg = s.get("stage", {})
        if cfg.fixture == "isotonic":
            iso = s.get("isotonic", {})
            mass = cfg.mass_kg if cfg.mass_kg is not None else float(iso.get("mass_kg", 0.2))
            g = float(iso.get("g_m_s2", 9.81))
            x_init = cfg.length_mm if cfg.length_mm is not None else \
                self.actuator.relaxed_length_mm(mass * g, 0.0)
            k_lin = 38.6 * params.force.x0_ref_mm / x0
            self.fixture = Isotonic(x0, x_init, mass, k_lin, float(iso.get("damping_ratio", 0.7)), g,
                                    perturb=cfg.perturb,
                                    masses_kg=iso.get("perturbation_masses_kg", (0.02, 0.05, 0.1)),
                                    mean_interval_s=float(iso.get("perturbation_mean_interval_s", 4.0)),
                                    noise=streams[4])
        elif cfg.fixture == "tendon":
            self.fixture = Tendon(x0, cfg.length_mm if cfg.length_mm is not None else x0)
        else:
            x_init = cfg.length_mm if cfg.length_mm is not None else x0
            self.fixture = Stage(x0, x_init, float(stage_cfg.get("max_speed_mm_s", 20.0)),
                                 float(stage_cfg.get("resolution_mm", 0.0)),
                                 movable=cfg.fixture == "isobaric")
        self.actuator.reset(self.fixture.length_mm, 0.0)
        ldc_cfg = dict(s.get("ldc1614", {}))
        if cfg.ldc_noise_uh is not None:
            ldc_cfg["noise_uh"] = cfg.ldc_noise_uh
        if cfg.ldc_spike_prob is not None:
            ldc_cfg["spike_prob"] = cfg.ldc_spike_prob
        if cfg.ldc_spike_uh is not None:
            ldc_cfg["spike_uh"] = cfg.ldc_spike_uh
        if cfg.ldc_drift_uh is not None:
            ldc_cfg["drift_sigma_uh"] = cfg.ldc_drift_uh
        if cfg.ldc_drift_tau_s is not None:
            ldc_cfg["drift_tau_s"] = cfg.ldc_drift_tau_s
        self.ldc = LDC1614(ldc_cfg, streams[0], self.dt_s) if cfg.ldc else None
        self.loadcell = HX711(s.get("hx711", {}), streams[1], cfg.loadcell_sps) if cfg.loadcell else None
        self.laser = Laser(s.get("laser", {}), streams[2]) if cfg.has_laser else None
        ps = params.pressure_sensor
        self.pressure_sensor = PressureSensor(ps.adc_bits, ps.noise_mpa, params.valve.range_mpa,
                                              streams[3]) if cfg.pressure_sensor else None
        self._stage = self.fixture if isinstance(self.fixture, Stage) else None
        self.n = 0
        self.t_s = 0.0

    # ---- commands ------------------------------------------------------------------------------
    def set_pressure(self, mpa: float) -> tuple[float, bool]:
        """Command the valve, clamped to [0, pressure_limit]; returns (applied setpoint, clamped?)."""
        lim = self.cfg.pressure_limit_mpa
        ok = math.isfinite(mpa)
        v = min(max(mpa, 0.0), lim) if ok else 0.0
        applied = self.valve.command(v)
        return applied, (not ok) or v != mpa

    def vent(self) -> None:
        self.valve.vent()

    def set_stage(self, length_mm: float, speed_mm_s: float | None = None) -> tuple[float, bool]:
        """Move the stage (isobaric only; raises ValueError otherwise)."""
        if not isinstance(self.fixture, Stage):
            raise ValueError("this fixture has no stage")
        return self.fixture.set_target(length_mm, speed_mm_s)

    # ---- stepping ------------------------------------------------------------------------------
    def advance(self) -> None:
        """Physics of one step (valve, actuator at the fixture's length, fixture motion)."""
        self.t_s = self.n * self.dt_s
        p = self.valve.step()
        x = self.fixture.length_mm
        f = self.actuator.step(x, p)
        self.fixture.advance(self.dt_s, f)
        self.n += 1

    def measure(self, sensed_inductance_uh: float | None = None) -> Reading:
        """Sensor readings of the state after :meth:`advance`; ``sensed_inductance_uh`` is the
        inductance the LDC sees (after crosstalk; default: the actuator's own)."""
        act = self.actuator
        l_sensed = act.inductance_uh if sensed_inductance_uh is None else sensed_inductance_uh
        r = _new_reading()
        r.t_s = self.t_s
        r.true_force_n = act.force_n
        r.true_length_mm = act.length_mm
        r.true_pressure_mpa = act.pressure_mpa
        r.true_inductance_uh = act.inductance_uh
        r.sensed_inductance_uh = l_sensed
        r.pressure_setpoint_mpa = self.valve.setpoint_mpa
        if self.ldc is not None:
            code = self.ldc.read(l_sensed)
            r.ldc_code = code
            r.inductance_uh = self.ldc.to_uh(code)
            r.spike = self.ldc.last_spike
        else:
            r.ldc_code = 0
            r.inductance_uh = _NAN
            r.spike = False
        r.pressure_mpa = self.pressure_sensor.read(act.pressure_mpa) if self.pressure_sensor is not None \
            else _NAN
        r.force_n = self.loadcell.read(self.t_s, act.force_n) if self.loadcell is not None else _NAN
        if self.laser is not None:
            r.length_mm = self.laser.read(act.length_mm)
        elif self._stage is not None:
            r.length_mm = self._stage.measured_mm() if self._stage.resolution_mm else act.length_mm
        else:
            r.length_mm = _NAN
        return r

    def step(self) -> Reading:
        """Advance one sample period and read the sensors (no crosstalk)."""
        self.advance()
        return self.measure()


@dataclass
class PlantGroup:
    """Several rigs stepped together with an inductance crosstalk matrix (see module doc)."""

    plants: list[RigPlant]
    crosstalk: np.ndarray | None = None
    _m: list[list[float]] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        n = len(self.plants)
        rates = {p.cfg.sample_rate_hz for p in self.plants}
        if len(rates) > 1:
            raise ValueError("all rigs of a group must share one sample rate")
        if self.crosstalk is None:
            self.crosstalk = np.zeros((n, n))
        m = np.asarray(self.crosstalk, dtype=float)
        if m.shape != (n, n):
            raise ValueError(f"crosstalk matrix must be {n}x{n}, got {m.shape}")
        if np.any(np.diag(m) != 0):
            raise ValueError("crosstalk matrix must have a zero diagonal")
        if not np.all(np.isfinite(m)):
            raise ValueError("crosstalk matrix must be finite")
        self.crosstalk = m
        self._m = m.tolist()
        self._coupled = bool(np.any(m))

    @classmethod
    def from_configs(cls, configs, crosstalk=None, params: SimParams | None = None) -> PlantGroup:
        return cls([RigPlant(c, params) for c in configs], crosstalk)

    def step(self) -> list[Reading]:
        plants = self.plants
        for p in plants:
            p.advance()
        if not self._coupled:
            return [p.measure() for p in plants]
        d = [p.actuator.inductance_uh - p.actuator.rest_inductance_uh for p in plants]
        out = []
        for i, p in enumerate(plants):
            row = self._m[i]
            l_i = p.actuator.inductance_uh + sum(row[j] * d[j] for j in range(len(plants)))
            out.append(p.measure(l_i))
        return out


def config_with(cfg: RigConfig, **kw) -> RigConfig:
    """``dataclasses.replace`` re-exported for scripts."""
    return replace(cfg, **kw)
