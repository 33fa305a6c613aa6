"""app.lightfile: a recovered or lost frame's record names the check that failed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from app.lightfile import light_record, state_reason


def _res(state, info):
    light = SimpleNamespace(sh=np.zeros((16, 3)), dominant_direction=np.array([0.0, -1.0, 0.0]),
                            dominant_color=np.ones(3), bands=4, fallback=False, gain=1.0,
                            diagnostics={})
    return SimpleNamespace(index=3, timestamp=0.1, state=state, light=light, ms={"total": 1.0},
                           info=info)


def test_recovered_and_lost_frames_say_why():
    rec = light_record(_res("recovered", {"first_try": "fitness 0.162 < 0.2", "fitness": 0.3}))
    assert rec["reason"] == "fitness 0.162 < 0.2; re-tracked with wide settings"
    rec = light_record(_res("recovered", {"first_try": "inlier rmse 0.0400 m > 0.03",
                                          "relocalised_from": 12}))
    assert rec["reason"] == "inlier rmse 0.0400 m > 0.03; relocalised from keyframe 12"
    lost = {"first_try": "implausible motion 30.0 cm / 2.0 deg (limit x1.0 of a 30 Hz frame)",
            "reason": "fitness 0.100 < 0.2", "relocalise": "tried keyframes [0]: none tracked"}
    assert light_record(_res("lost", lost))["reason"] == (
        "implausible motion 30.0 cm / 2.0 deg (limit x1.0 of a 30 Hz frame); then fitness 0.100 "
        "< 0.2; tried keyframes [0]: none tracked")
    assert light_record(_res("lost", {"reason": "too little valid depth"}))["reason"] == (
        "too little valid depth")
    assert "reason" not in light_record(_res("tracking", {"first_try": "x"}))
    assert state_reason("lost", {}) == "no reason recorded"


def test_envmap_up_is_the_floor_else_the_sensors_gravity(tmp_path):
    """final_light's maps: up = the floor's normal when found, else the sensor's gravity up
    (Pipeline.gravity_up), else the world's -y."""
    import json

    from app.lightfile import LightRecords, final_light

    res = _res("tracking", {})
    records = LightRecords("track")
    records.add(None, res)
    g_up = np.array([0.6, -0.8, 0.0])
    cases = [(SimpleNamespace(floor=None, gravity_up=g_up), g_up),
             (SimpleNamespace(floor=SimpleNamespace(normal=np.array([0.0, -1.0, 0.0])), gravity_up=g_up),
              (0.0, -1.0, 0.0)),
             (SimpleNamespace(floor=None, gravity_up=None), (0.0, -1.0, 0.0))]
    for i, (pipe, up) in enumerate(cases):
        final_light(records, res, pipe, tmp_path / str(i), {})
        got = json.loads((tmp_path / str(i) / "envmap_engines.json").read_text())["up"]
        np.testing.assert_allclose(got, up, atol=1e-6)



def test_a_frame_recovered_after_lost_ones_says_so():
    rec = light_record(_res("recovered", {"first_try": "the 2 frame(s) before it were lost", "after_lost": 2}))
    assert rec["reason"] == "the 2 frame(s) before it were lost; tracked again with wide settings"
