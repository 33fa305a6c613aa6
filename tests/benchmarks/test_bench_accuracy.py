"""benchmarks/bench_accuracy.py's helpers: the ray-length variants of a preset, the per-frame line,
and one tiny run through the whole pipeline."""

from __future__ import annotations

import json

import pytest

from core.config import get_method
from tests.conftest import load_benchmark


@pytest.fixture(scope="module")
def ba():
    return load_benchmark("bench_accuracy")


def test_ray_length_variant_is_a_copy_with_only_the_length_changed(ba):
    assert ba.with_ray_length("ART4", None) == "ART4"
    name = ba.with_ray_length("ART4", 3.0)
    assert name == "ART4@3m"
    v, base = get_method(name), get_method("ART4")
    assert v.max_ray_length == 3.0 and base.max_ray_length == 0.10
    for f in ("spacing", "adaptive", "interleave", "rays", "world_cache"):
        assert getattr(v, f) == getattr(base, f)
    assert ba.with_ray_length("ART4", 3.0) == name  # registered once, found again
    # (conftest's autouse fixture takes the copy out of the global registry again)


def test_per_frame_line_takes_every_kth_frame_and_the_last(ba):
    r = {"dot_frames": [5, 6, 7, 8, 9, 10, 11], "dots": [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3]}
    assert ba.per_frame_line(r, 5) == "    frame 5: 0.900, 10: 0.400, 11: 0.300"
    assert ba.per_frame_line(r, 1).count(":") == 7


def test_run_one_records_each_scored_frames_dot(ba):
    r = ba.run_one("static", "uniform", "REG8", 8, (80, 60), "recording")
    assert set(r["dot_frames"]) <= {5, 6, 7} and r["dot_frames"] == sorted(r["dot_frames"])
    assert len(r["dots"]) == r["frames_used"] > 0
    assert abs(sum(r["dots"]) / len(r["dots"]) - r["dot_mean"]) < 1e-12
    assert 0 <= r["flicker"] < 1 and r["flicker_settled"] != r["flicker_settled"]  # 8 < 40 frames
    # the synthetic area light with an estimate of 3 bands or fewer (2 at this size): the
    # radiance-map error is mostly the truth's bands the estimate lacks (its own first three
    # bands score about 1.46); the irradiance error has no such floor
    assert r["bands_median"] <= 3
    assert 1.3 < r["env_err_floor_median"] <= r["env_err_median"] + 0.3
    assert 0 <= r["irr_err_median"] < r["env_err_median"]


def test_plot_accuracy_labels_rows_and_writes_a_png(tmp_path):
    pa = load_benchmark("plot_accuracy")
    row = {"sequence": "both-move", "albedo": "uniform", "method": "ART4", "dots": [0.9, 0.8],
           "dot_frames": [5, 6]}
    runs = [{"set": [], "rows": [row]},
            {"set": ["light.gain_mode=fixed"], "rows": [row, {**row, "method": "RM"}]},
            {"set": [], "rows": [{**row, "method": "ART4@3m"}]}]
    assert pa.row_label(runs[0], row, False) == "ART4 (defaults)"
    assert pa.row_label(runs[1], row, True) == "both-move/uniform ART4 light.gain_mode=fixed"
    assert pa.row_label(runs[2], runs[2]["rows"][0], False) == "ART4@3m"
    files = []
    for i, r in enumerate(runs):
        files.append(tmp_path / f"{i}.json")
        files[-1].write_text(json.dumps(r))
    out = tmp_path / "p.png"
    pa.plot(pa.load_runs([str(f) for f in files]), str(out), "t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"rows": [{"method": "RM"}]}))
    with pytest.raises(SystemExit, match="old.json: no per-frame dots"):
        pa.load_runs([str(old)])


@pytest.mark.slow
def test_run_one_on_light_switch_records_the_follow_terms(ba, tmp_path):
    # 160x120: at 80x60 REG8 draws fewer samples (about 40) than the estimator's min_samples, so
    # nearly every frame is the neutral fallback and whether anything is followed is chance
    r = ba.run_one("light-switch", "uniform", "REG8", 12, (160, 120), "recording")
    assert len(r["switches"]) == 2 and r["switches"] == sorted(r["switches"])
    assert len(r["floor_error"]) == len(r["floor_error_probe"]) == 12
    assert len(r["dots_probe"]) == len(r["dots"])
    assert all(v >= 0 for v in r["floor_error"] + r["floor_error_probe"])
    # the frame where `follow` says the estimate caught up has the floor error the test accepts
    assert any(n is not None for n in r["follow"] + r["follow_probe"])  # (here: the switch on)
    for errs, follow in ((r["floor_error"], r["follow"]), (r["floor_error_probe"], r["follow_probe"])):
        for s, n in zip(r["switches"], follow, strict=True):
            if n is not None:
                assert errs[s + n] <= 0.2
    pa = load_benchmark("plot_accuracy")
    f = tmp_path / "ls.json"
    f.write_text(json.dumps({"set": [], "rows": [r]}))
    out = tmp_path / "follow.png"
    pa.main([str(f), "--out", str(out), "--follow"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    static = {**r, "switches": [], "floor_error": [], "floor_error_probe": []}
    f.write_text(json.dumps({"set": [], "rows": [static]}))
    with pytest.raises(SystemExit, match="no row with light switches"):
        pa.main([str(f), "--out", str(out), "--follow"])


def test_true_normals_replace_the_raycast_normals(ba):
    """With --true-normals the pipeline's raycast normals are the room's true ones wherever both
    see the room; `dynamic` (whose moving box the truth does not know) is refused."""
    import numpy as np

    from app.pipeline import Pipeline
    from core.config import load_config
    from core.io.recordings import open_recording
    from core.synth import ensure_sequence, surface_truth

    src = open_recording(ensure_sequence("static", "uniform", 2, (80, 60), 0, progress=False))
    f = next(iter(src.frames()))
    _, n, hit = surface_truth(src.intrinsics, f.world_from_camera)
    pipe = Pipeline(load_config(overrides={"method": "REG8"}), src.intrinsics, None,
                    poses="recording", render=False)
    ba.use_true_normals(pipe)
    r = pipe.step(f)
    v = r.maps.valid & hit
    assert v.mean() > 0.1  # the model after its first frame
    np.testing.assert_array_equal(r.maps.normals[v], n[v])
    with pytest.raises(SystemExit, match="dynamic"):
        ba.run_one("dynamic", "uniform", "REG8", 2, (80, 60), "recording", true_normals=True)


def _row(seq, albedo, method, follow=(), follow_probe=()):
    return {"sequence": seq, "albedo": albedo, "method": method, "dot_mean": 0.99851,
            "dot_std": 0.0012, "dot_probe_mean": 0.9871, "env_err_median": 1.5, "env_err_floor_median": 1.4642,
            "irr_err_median": 0.2345, "irr_err_upward_median": 0.1, "lost": 0, "bands_median": 3.0,
            "rt_light_ms": 42.04, "follow": list(follow), "follow_probe": list(follow_probe)}


def test_markdown_table_is_the_readme_form_in_table_order(ba, tmp_path, capsys):
    """--markdown / --from-json: the README's accuracy table, rows ordered by sequence, albedo and
    the methods' first appearance, `-` where there is no switch to follow, `never` for None."""
    rows = [_row("light-switch", "uniform", "ART4", [None, 1], [1, 1]), _row("static", "varied", "RM"),
            _row("static", "uniform", "ART4"), _row("static", "uniform", "RM")]
    lines = ba.markdown_table(rows).splitlines()
    assert lines[0].startswith("| sequence | albedo | method | dot mean |") and lines[1].startswith("|---|")
    assert [tuple(c.strip() for c in ln.split("|")[1:4]) for ln in lines[2:]] == [
        ("static", "uniform", "ART4"), ("static", "uniform", "RM"), ("static", "varied", "RM"),
        ("light-switch", "uniform", "ART4")]
    assert lines[2] == ("| static | uniform | ART4 | 0.999 | 0.001 | 0.987 | 1.500 (1.464) | 0.234 "
                        "| 0.100 | 0 | 3 | 42.0 | - |")
    assert lines[-1].endswith("| never, 1; 1, 1 |")
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"rows": rows[:2]}))
    b.write_text(json.dumps({"rows": rows[2:]}))
    ba.main(["--from-json", str(a), str(b)])
    assert capsys.readouterr().out.strip() == ba.markdown_table(rows)
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(SystemExit, match="bad.json: not a --json file"):
        ba.main(["--from-json", str(bad)])
    bad.write_text(json.dumps({"rows": [{"sequence": "static"}]}))
    with pytest.raises(SystemExit, match="lacks a field"):
        ba.main(["--from-json", str(bad)])


def test_lamp_in_view_and_found(ba):
    """The emitter columns' helpers: the lamp projects into the first view (and not when the
    camera turns away), and an estimate lists it only with an emitter at the lamp."""
    import numpy as np

    from core.light.emitters import Emitter
    from core.synth import intrinsics_for, lamp_centre_world

    intr = intrinsics_for((640, 480))
    assert ba.lamp_in_view(intr, np.eye(4))
    back = np.diag([-1.0, 1.0, -1.0, 1.0])  # turned 180 degrees about y
    assert not ba.lamp_in_view(intr, back)

    class L:
        emitters = []

    assert not ba.lamp_found(L())
    e = Emitter(np.array([0.0, -1.0, 0.0]), 0.01, np.ones(3), lamp_centre_world() + 0.05, 20)
    L.emitters = [e]
    assert ba.lamp_found(L())
    L.emitters = [Emitter(e.direction, 0.01, np.ones(3), lamp_centre_world() + 1.0, 20)]
    assert not ba.lamp_found(L())
