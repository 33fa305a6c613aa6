"""The frame loop's schedules (core.config.SCHEDULES): every-frame is the reference; a staggered
schedule runs fusion, the sampler and the light on some frames only, says so per frame, and stays
close to the reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.pipeline import SCHEDULED, Pipeline
from core.config import SCHEDULES, load_config
from core.errors import ConfigError
from core.io.recordings import open_recording
from core.scene.spec import load_scene_spec

FRAMES = 16
#: staggered against every-frame over FRAMES frames of cam-move at 160x120 (REG4): the final light's
#: dominant directions agree to DOT_MIN and the tracked camera positions to POS_M
DOT_MIN = 0.99
POS_M = 0.005


def _run(seq, schedule, method="REG4"):
    src = open_recording(seq)
    cfg = load_config(overrides={"method": method, "schedule": schedule})
    pipe = Pipeline(cfg, src.intrinsics, load_scene_spec("single"), render=False)
    return pipe, [pipe.step(src[i]) for i in range(FRAMES)]


@pytest.fixture(scope="module")
def cam_move(synth_seq):
    return synth_seq("cam-move", "uniform", frames=FRAMES)


@pytest.fixture(scope="module")
def every(cam_move):
    return _run(cam_move, "every-frame")[1]


@pytest.mark.slow
def test_every_frame_runs_every_stage(every):
    assert all(tuple(s for s in r.ran if s != "mesh") == SCHEDULED for r in every)
    assert [i for i, r in enumerate(every) if "mesh" in r.ran] == [0, 10]  # the first, then mesh_every 10 fused frames later
    assert all(r.ages == {"model": 0, "transfer": 0, "light": 0} for r in every)


@pytest.mark.slow
def test_stagger3_spreads_the_stages_and_says_how_old_they_are(cam_move, every):
    pipe, got = _run(cam_move, "stagger3")
    # the first frame makes the model, its mesh, the transfer and the light
    assert got[0].ran == ("integrate", "mesh", "rt", "light")
    last = {s: 0 for s in (*SCHEDULED, "mesh")}
    for i, r in enumerate(got):
        for s in r.ran:
            last[s] = i
        assert r.ages == {"model": i - last["integrate"], "transfer": i - last["rt"],
                          "light": i - last["light"]}, (i, r.ran, r.ages)
        if i:
            assert ("light" in r.ran) == (i % 3 == 2), (i, r.ran)  # by its slot only
            warm = i < SCHEDULES["stagger3"].warmup  # fusion on every frame while the model is young
            assert ("integrate" in r.ran) == (warm or i % 3 == 0), (i, r.ran)
    # the sampler ran by its slot, and besides only when the scene was placed or changed
    extra = [i for i, r in enumerate(got) if "rt" in r.ran and i % 3 != 1]
    assert len(extra) <= 2, extra
    # after the warm-up no frame runs more than one slow stage (the mesh with the light, the
    # cheapest), and frames without the sampler reuse its result
    assert all(len([s for s in r.ran if s != "mesh"]) <= 1 for r in got[SCHEDULES["stagger3"].warmup:])
    # due after 10 more fused frames (frames 1-9 and 12), on the light's slot
    assert [i for i, r in enumerate(got) if "mesh" in r.ran] == [0, 14]
    reused = [r for r in got if "rt" not in r.ran]
    assert reused and all(r.transfer.rays_traced == 0 and "reused" in r.transfer.stats for r in reused)
    # close to the reference loop
    a, b = every[-1].light.dominant_direction, got[-1].light.dominant_direction
    assert float(a @ b) >= DOT_MIN
    pos = np.array([np.linalg.norm(x.world_from_camera[:3, 3] - y.world_from_camera[:3, 3])
                    for x, y in zip(every, got)])
    assert pos.max() <= POS_M, pos


@pytest.mark.slow
def test_camera_motion_runs_the_sampler_early(cam_move):
    twitchy = dataclasses.replace(SCHEDULES["stagger6"], name="twitchy", move_m=1e-6, move_deg=1e-6)
    SCHEDULES["twitchy"] = twitchy
    try:
        _, got = _run(cam_move, "twitchy")
    finally:
        del SCHEDULES["twitchy"]
    # cam-move moves every frame: past a micrometre the sampler runs on every frame
    assert all("rt" in r.ran for r in got)
    warm = twitchy.warmup
    assert sum("integrate" in r.ran for r in got) == warm + sum(1 for i in range(warm, FRAMES) if i % 6 in (0, 3))


def test_unknown_schedule_names_the_key():
    with pytest.raises(ConfigError, match="key 'schedule'.*unknown schedule 'fast'.*every-frame"):
        load_config(overrides={"schedule": "fast"})
    assert load_config(overrides={"schedule": "STAGGER3"}).schedule == "stagger3"
