"""The actuator's per-sample encoder (wire.fields_encoder) writes exactly what wire.encode writes."""

from __future__ import annotations

import dataclasses
import math

import pytest

from actuator import wire
from actuator.wire import ActuatorState, RawInductance


def test_fields_encoder_matches_encode_for_state_and_raw():
    st = ActuatorState(seq=7, rig_seq=70000, t_rig_s=1.25, t_host_ns=1_700_000_000_123_456_789, t_pub_ns=5,
                       force_est_n=1.5, dforce_est_n_per_s=-0.25, force_std_n=0.05, length_est_mm=math.nan,
                       inductance_uh=10.4321, inductance_filtered_uh=10.43, pressure_mpa=0.3, command_mpa=0.31,
                       setpoint=math.nan, force_sensor_n=1.49, length_sensor_mm=math.nan, confidence=0.9, nis=1.1,
                       mode=int(wire.Mode.FORCE), feedback=2, branch=-1, health=int(wire.Health.SEQ_GAP),
                       lost_frames=3, rejected_cmds=1)
    enc = wire.fields_encoder(ActuatorState)
    assert enc(*dataclasses.astuple(st)) == wire.encode(st)
    raw = RawInductance(rig_seq=9, t_rig_s=0.5, t_host_ns=123, inductance_uh=10.1, pressure_mpa=0.2,
                        command_mpa=0.3, force_sensor_n=math.nan)
    assert wire.fields_encoder(RawInductance)(*dataclasses.astuple(raw)) == wire.encode(raw)
    back = wire.decode(enc(*dataclasses.astuple(st)))
    assert back.rig_seq == 70000 and back.branch == -1 and math.isnan(back.setpoint)


def test_fields_encoder_errors_are_wire_errors():
    enc = wire.fields_encoder(ActuatorState)
    with pytest.raises(wire.WireError):
        enc(1, 2, 3.0)  # too few values
    with pytest.raises(wire.WireError):
        enc(*([0] * 18), 1, 1, 1, 1, 1, -1)  # a negative u32
    with pytest.raises(wire.WireError, match="no fixed-layout"):
        wire.fields_encoder(wire.ActuatorCommand)  # has a string field
