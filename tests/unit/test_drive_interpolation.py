"""Drives: the interpolation time period 0x60C2, the period of the torque set points in cyclic synchronous modes.

Sub 1 (value, UNSIGNED8) x 10^(sub 2, index, INTEGER8 -6..0) s. The value 0 (the EDS default) means not set: the
communication cycle period 0x1006 is used, as before the object existed; 0 there too: the axis measures it.
"""

from __future__ import annotations

import struct

import pytest

from drives import IDEAL_DRIVE, DriveParameters
from drives.testing import DriveRig

VALUE_TOO_LOW = 0x0609_0032
VALUE_TOO_HIGH = 0x0609_0031


def _abort_code(response: bytes | None) -> int | None:
    assert response is not None
    return int(struct.unpack_from("<I", response, 4)[0]) if response[0] == 0x80 else None


def _write(rig: DriveRig, index: int, sub: int, value: int, size: int) -> int | None:
    """The abort code of an expedited write, None when it was accepted."""
    return _abort_code(rig.sdo_write(1, index, sub, value, size))


def _read(rig: DriveRig, index: int, sub: int, fmt: str) -> int:
    response = rig.sdo_read(1, index, sub)
    assert response is not None and response[0] & 0xE0 == 0x40, response
    return int(struct.unpack_from(fmt, response, 4)[0])


@pytest.mark.parametrize("params", [DriveParameters(), DriveParameters(**IDEAL_DRIVE)], ids=["bench", "ideal"])
def test_the_set_points_period_is_0x60c2_when_set_else_0x1006(params: DriveParameters) -> None:
    with DriveRig(params=params) as rig:
        rig.poll()
        drive = rig.drives[1]
        assert (_read(rig, 0x60C2, 0, "<B"), _read(rig, 0x60C2, 1, "<B"), _read(rig, 0x60C2, 2, "<b")) == (2, 0, -3)
        assert drive.setpoint_period_s == 0.0  # neither set
        assert _write(rig, 0x1006, 0, 500, 4) is None
        assert drive.setpoint_period_s == pytest.approx(500e-6)
        assert _write(rig, 0x60C2, 2, -3 & 0xFF, 1) is None  # index first: the value is still 0, nothing changes
        assert drive.setpoint_period_s == pytest.approx(500e-6)
        assert _write(rig, 0x60C2, 1, 2, 1) is None
        assert drive.setpoint_period_s == pytest.approx(2e-3)  # 2 x 10^-3 s, not 0x1006
        assert _write(rig, 0x60C2, 2, -4 & 0xFF, 1) is None
        assert drive.setpoint_period_s == pytest.approx(200e-6)
        assert (_read(rig, 0x60C2, 1, "<B"), _read(rig, 0x60C2, 2, "<b")) == (2, -4)
        assert _write(rig, 0x1006, 0, 1000, 4) is None  # 0x60C2 stays in use
        assert drive.setpoint_period_s == pytest.approx(200e-6)
        assert _write(rig, 0x60C2, 1, 0, 1) is None  # not set again: 0x1006
        assert drive.setpoint_period_s == pytest.approx(1e-3)
        # the axis's numerics take the period in use (the bench axis: its estimator and current loop constants)
        if hasattr(drive.axis, "_cycle_period_s"):
            assert drive.axis._cycle_period_s == pytest.approx(1e-3)
        else:
            assert drive.axis._hold_s == pytest.approx(1.5e-3)


def test_an_index_out_of_range_is_refused_and_changes_nothing() -> None:
    with DriveRig() as rig:
        rig.poll()
        drive = rig.drives[1]
        assert _write(rig, 0x60C2, 1, 5, 1) is None
        assert _write(rig, 0x60C2, 2, -4 & 0xFF, 1) is None
        assert drive.setpoint_period_s == pytest.approx(500e-6)
        assert _write(rig, 0x60C2, 2, -7 & 0xFF, 1) == VALUE_TOO_LOW
        assert _write(rig, 0x60C2, 2, 1, 1) == VALUE_TOO_HIGH
        assert _read(rig, 0x60C2, 2, "<b") == -4
        assert drive.setpoint_period_s == pytest.approx(500e-6)


def test_reset_node_brings_0x60c2_back_to_not_set() -> None:
    with DriveRig() as rig:
        rig.poll()
        drive = rig.drives[1]
        assert _write(rig, 0x60C2, 2, -3 & 0xFF, 1) is None
        assert _write(rig, 0x60C2, 1, 1, 1) is None
        assert drive.setpoint_period_s == pytest.approx(1e-3)
        rig.nmt(0x81, 1)  # reset node: every object at its default (0x1006 too: 0)
        rig.advance(0.01)
        assert (_read(rig, 0x60C2, 1, "<B"), _read(rig, 0x60C2, 2, "<b")) == (0, -3)
        assert drive.setpoint_period_s == 0.0
        assert _write(rig, 0x1006, 0, 500, 4) is None
        assert drive.setpoint_period_s == pytest.approx(500e-6)
