"""Helpers shared by the sensor tests (tests/core/io/test_sensors_base.py, tests/test_sensor_*.py): the
check that a real library with no device attached fails fast with a one-line SensorError, and the
tolerance of depth converted to metres."""

from __future__ import annotations

import time

import pytest

from core.io.sensors import SensorError, open_sensor

#: a backend with no device must give up within this many seconds (issue: "within seconds").
NO_DEVICE_MAX_S = 5.0
#: float32 depth in metres after the unit conversion: exact to float32 rounding of mm values.
DEPTH_ATOL_M = 1e-6


def _expect_no_device(name: str, **opts) -> str:
    t0 = time.monotonic()
    try:
        src = open_sensor(name, **opts)
    except SensorError as e:
        dt = time.monotonic() - t0
        msg = str(e)
        assert dt < NO_DEVICE_MAX_S, f"{name}: took {dt:.1f} s to report no device"
        assert "\n" not in msg, f"{name}: error is not one line: {msg!r}"
        return msg
    src.close()
    pytest.skip(f"a {name} device is connected; the no-device path cannot be tested here")
