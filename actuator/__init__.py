"""actuator: the ground of ptca — one FR-PTCA's model, calibration, observer, control and recordings.

The public API of the core is re-exported here (``from actuator import HybridObserver``).  Names are
loaded lazily (PEP 562) so that ``import actuator.errors`` — which the ``ptca`` entry point does at
start-up — stays free of numpy/scipy.

Modules: :mod:`actuator.model` (L(F,P), dynamic model), :mod:`actuator.params` (parameter file),
:mod:`actuator.recording` (CSV contract), :mod:`actuator.calibration` (fit),
:mod:`actuator.observer` (hybrid EKF-optimisation observer), :mod:`actuator.length`
(hysteresis-aware length estimator), :mod:`actuator.stop_length` (the opt-in forward length model),
:mod:`actuator.control` (PID + feedforward), :mod:`actuator.evaluation` (scoring against a
recording's sensors), :mod:`actuator.ranges` (the input against the calibration), :mod:`actuator.errors`
(user-facing errors).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: public name -> defining module
_EXPORTS: dict[str, str] = {
    # errors
    "PtcaError": "actuator.errors",
    "InputError": "actuator.errors",
    # model
    "N_PARAMS": "actuator.model",
    "FORCE_FLOOR_N": "actuator.model",
    "InductanceModel": "actuator.model",
    "DynamicModel": "actuator.model",
    "SwingGain": "actuator.model",
    "lambdas": "actuator.model",
    "inductance_uh": "actuator.model",
    "dinductance_dforce": "actuator.model",
    # params
    "PARAMS_FORMAT": "actuator.params",
    "PARAMS_VERSION": "actuator.params",
    "ActuatorParams": "actuator.params",
    "NoiseLevels": "actuator.params",
    "Ranges": "actuator.params",
    # recording
    "Recording": "actuator.recording",
    "RecordingWriter": "actuator.recording",
    "read_recording": "actuator.recording",
    "write_recording": "actuator.recording",
    "STANDARD_COLUMNS": "actuator.recording",
    "REQUIRED_COLUMNS": "actuator.recording",
    "OPTIONAL_COLUMNS": "actuator.recording",
    # calibration
    "CalibrationOptions": "actuator.calibration",
    "CalibrationResult": "actuator.calibration",
    "InductanceFit": "actuator.calibration",
    "DynamicFit": "actuator.calibration",
    "LevelStats": "actuator.calibration",
    "calibrate": "actuator.calibration",
    "fit_inductance_model": "actuator.calibration",
    "fit_dynamic_model": "actuator.calibration",
    "SwingGainFit": "actuator.calibration",
    "fit_swing_gain": "actuator.calibration",
    # length (hysteresis-aware length estimator)
    "PILengthModel": "actuator.length",
    "PILengthEstimator": "actuator.length",
    "LengthFit": "actuator.length",
    "LengthModelError": "actuator.length",
    "fit_pi_length": "actuator.length",
    "identify_length_model": "actuator.length",
    "estimator_for": "actuator.length",
    # the forward stop-operator length model (opt-in: ptca calibrate --length-model stop)
    "StopLengthModel": "actuator.stop_length",
    "StopLengthEstimator": "actuator.stop_length",
    "fit_stop_length": "actuator.stop_length",
    # evaluation (scoring an estimate against the recording's sensors)
    "tracking_metrics": "actuator.evaluation",
    "branch_check": "actuator.evaluation",
    "BranchCheck": "actuator.evaluation",
    "peak_forces": "actuator.evaluation",
    "branch_flips": "actuator.evaluation",
    "branch_flip_spans": "actuator.evaluation",
    # the sample against the parameter file's calibration (OUT_OF_RANGE, ptca estimate's warnings)
    "RangeCheck": "actuator.ranges",
    "OutOfRange": "actuator.ranges",
    "range_warnings": "actuator.ranges",
    # the opt-in offset front-end of the observer
    "OffsetBounds": "actuator.offset",
    # observer
    "HybridObserver": "actuator.observer",
    "ObserverConfig": "actuator.observer",
    "Estimate": "actuator.observer",
    "ObserverStats": "actuator.observer",
    "Passage": "actuator.passage",
    "KERNELS": "actuator.observer",
    "run_observer": "actuator.observer",
    "smooth_rts": "actuator.observer",
    # recording protocols on a rig (ptca record)
    "Isobaric": "actuator.rig_protocols",
    "Fig7": "actuator.rig_protocols",
    "Rest": "actuator.rig_protocols",
    "ProtocolRunner": "actuator.rig_protocols",
    "ProtocolError": "actuator.rig_protocols",
    # control
    "Controller": "actuator.control",
    "ControllerConfig": "actuator.control",
    "ControllerState": "actuator.control",
    "ControlMode": "actuator.control",
    "Feedback": "actuator.control",
    "AntiWindup": "actuator.control",
    "Sine": "actuator.control",
    "Triangle": "actuator.control",
    "Step": "actuator.control",
    "make_trajectory": "actuator.control",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'actuator' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # cache: later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs: the same names, eagerly
    from actuator.calibration import (  # noqa: F401
        CalibrationOptions,
        CalibrationResult,
        DynamicFit,
        InductanceFit,
        LevelStats,
        SwingGainFit,
        calibrate,
        fit_dynamic_model,
        fit_inductance_model,
        fit_swing_gain,
    )
    from actuator.control import (  # noqa: F401
        AntiWindup,
        Controller,
        ControllerConfig,
        ControllerState,
        ControlMode,
        Feedback,
        Sine,
        Step,
        Triangle,
        make_trajectory,
    )
    from actuator.errors import InputError, PtcaError  # noqa: F401
    from actuator.evaluation import (  # noqa: F401
        BranchCheck,
        branch_check,
        branch_flip_spans,
        branch_flips,
        peak_forces,
        tracking_metrics,
    )
    from actuator.length import (  # noqa: F401
        LengthFit,
        LengthModelError,
        PILengthEstimator,
        PILengthModel,
        estimator_for,
        fit_pi_length,
        identify_length_model,
    )
    from actuator.model import (  # noqa: F401
        FORCE_FLOOR_N,
        N_PARAMS,
        DynamicModel,
        InductanceModel,
        SwingGain,
        dinductance_dforce,
        inductance_uh,
        lambdas,
    )
    from actuator.observer import (  # noqa: F401
        Estimate,
        HybridObserver,
        ObserverConfig,
        ObserverStats,
        run_observer,
        smooth_rts,
    )
    from actuator.offset import OffsetBounds  # noqa: F401
    from actuator.params import PARAMS_FORMAT, PARAMS_VERSION, ActuatorParams, NoiseLevels, Ranges  # noqa: F401
    from actuator.ranges import OutOfRange, RangeCheck, range_warnings  # noqa: F401
    from actuator.recording import (  # noqa: F401
        OPTIONAL_COLUMNS,
        REQUIRED_COLUMNS,
        STANDARD_COLUMNS,
        Recording,
        RecordingWriter,
        read_recording,
        write_recording,
    )
    from actuator.stop_length import StopLengthEstimator, StopLengthModel, fit_stop_length  # noqa: F401
