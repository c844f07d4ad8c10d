"""Moved to :mod:`actuator.length` (the hysteresis-aware length estimator is now part of the actuator
core: identified by ``ptca calibrate``, stored in the parameter file, used by ``ptca estimate`` and
the live process).  These names are re-exported for old imports."""

from actuator.length import PILengthEstimator, PILengthModel, fit_pi_length

__all__ = ["PILengthModel", "PILengthEstimator", "fit_pi_length"]
