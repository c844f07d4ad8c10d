"""Wire codecs: binary round trips, JSON round trips, and malformed payloads → WireError only."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator import wire
from actuator.wire import (
    ActuatorCommand,
    ActuatorState,
    CommandKind,
    CommandReply,
    Keys,
    Mode,
    RobotShape,
    Stop,
    TipTarget,
    WireError,
)


def _state(**kw):
    base = dict(seq=7, rig_seq=70000, t_rig_s=12.5, t_host_ns=123456789, t_pub_ns=123456999, force_est_n=1.5,
                dforce_est_n_per_s=0.25, force_std_n=0.01, length_est_mm=120.0, inductance_uh=10.4321,
                inductance_filtered_uh=10.43, pressure_mpa=0.3, command_mpa=0.31, setpoint=math.nan,
                force_sensor_n=1.49, length_sensor_mm=math.nan, confidence=0.9, nis=1.1, mode=Mode.FORCE,
                feedback=2, branch=-1, health=int(wire.Health.SEQ_GAP), lost_frames=3, rejected_cmds=1)
    base.update(kw)
    return ActuatorState(**base)


def test_state_round_trip_binary_and_json():
    s = _state()
    back = wire.decode(wire.encode(s))
    assert back.seq == 7 and back.rig_seq == 70000 and back.branch == -1
    assert back.inductance_uh == pytest.approx(10.4321, abs=1e-12)  # f64 keeps µH resolution
    assert back.force_est_n == pytest.approx(1.5) and math.isnan(back.setpoint)
    j = wire.from_json(wire.to_json(s))
    assert j.seq == s.seq and math.isnan(j.setpoint) and j.length_est_mm == s.length_est_mm


def test_other_messages_round_trip():
    msgs = [ActuatorCommand(cmd_seq=1, kind=CommandKind.SETPOINT, mode=Mode.FORCE, setpoint=2.0, sender="gw"),
            CommandReply(cmd_seq=1, code=wire.ReplyCode.BAD_VALUE, message="setpoint is NaN"),
            TipTarget(0.01, -0.02, 0.2, seq=4, sender="cli"), Stop(reason="button", sender="gateway")]
    for m in msgs:
        assert wire.decode(wire.encode(m)) == m
        assert wire.from_json(wire.to_json(m)) == m


def test_shape_round_trip_with_truth():
    pts = np.linspace([0, 0, 0], [0.01, 0, 0.2], 21)
    s = RobotShape(3, 99, pts, (1.0, 0.0, 0.0, 0.0), 0.002, held=True, true_points_m=pts + 0.001)
    b = wire.decode(wire.encode(s))
    assert b.held and b.points_m.shape == (21, 3)
    np.testing.assert_allclose(b.points_m, pts, atol=1e-7)
    np.testing.assert_allclose(b.true_points_m, pts + 0.001, atol=1e-7)


def test_wrong_version_type_and_truncation_are_wire_errors():
    raw = bytearray(wire.encode(_state()))
    with pytest.raises(WireError, match="version"):
        wire.decode(bytes([9]) + raw[1:])
    with pytest.raises(WireError, match="unknown message type"):
        wire.decode(bytes([1, 200]) + raw[2:])
    with pytest.raises(WireError, match="truncated"):
        wire.decode(raw[:-3])
    with pytest.raises(WireError, match="expected ActuatorCommand"):
        wire.decode(raw, expect=ActuatorCommand)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise_anything_but_wire_error(data):
    try:
        wire.decode(data)
    except WireError:
        pass


def test_keys():
    k = Keys("demo")
    assert k.state("a1") == "ptca/demo/act/a1/state"
    assert k.actuator("a1") == "ptca/demo/act/a1"
    assert Keys.actuator_id("ptca/demo/act/a7/cmd") == "a7"
    assert Keys.actuator_id("ptca/demo/shape") is None
    with pytest.raises(wire.PtcaError):
        Keys("bad/name")
    with pytest.raises(wire.PtcaError):
        k.actuator("a*")


def test_docs_list_every_field():
    from pathlib import Path

    doc = (Path(__file__).parent.parent / "docs" / "zenoh.md").read_text()
    for cls, layout in wire._LAYOUTS.items():
        assert f"### {cls.__name__}" in doc
        for name, _ in layout:
            assert f"`{name}`" in doc, name


def test_raw_inductance_round_trip_and_key():
    m = wire.RawInductance(rig_seq=9, t_rig_s=2.5, t_host_ns=1234, inductance_uh=10.123456789, pressure_mpa=0.25,
                           command_mpa=0.3, force_sensor_n=math.nan)
    b = wire.decode(wire.encode(m), expect=wire.RawInductance)
    assert b.inductance_uh == m.inductance_uh and b.t_host_ns == 1234 and math.isnan(b.force_sensor_n)
    j = wire.from_json(wire.to_json(m))
    assert j.rig_seq == 9 and math.isnan(j.force_sensor_n)
    assert Keys("demo").raw("a1") == "ptca/demo/act/a1/raw"
    assert Keys.actuator_id(Keys("demo").raw("a2")) == "a2"
