"""Command line: help with examples everywhere, one-line errors with exit status 2."""

import subprocess
import sys

import pytest

from app.cli import COMMANDS, main
from tests.conftest import ROOT


@pytest.mark.parametrize("cmd", sorted(COMMANDS))
def test_help_has_examples(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and f"probeless {cmd}" in out


def _run(*args):
    p = subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    return p.returncode, p.stdout, p.stderr


@pytest.mark.slow
def test_missing_recording_is_one_line():
    rc, out, err = _run("play", "/nonexistent/rec", "--headless", "--out", "/tmp/x")
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "/nonexistent/rec" in lines[0] and "TUM" in lines[0]


@pytest.mark.slow
def test_eval_from_an_empty_cache_is_one_line(tmp_path):
    rc, out, err = _run("eval", "--from-cache", "--out", str(tmp_path / "none"))
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no cached run for static/uniform/RM" in lines[0], err


@pytest.mark.slow
def test_unknown_preset_lists_known(tmp_path):
    rc, out, err = _run("estimate", str(ROOT / "recordings" / "sample"), "--method", "FAST",
                        "--out", str(tmp_path / "l.json"))
    assert rc == 2
    assert "FAST" in err and "ART4" in err and "RM" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_bad_config_key_names_it(tmp_path):
    rc, out, err = _run("estimate", str(ROOT / "recordings" / "sample"), "--set",
                        "light.bandz=3", "--out", str(tmp_path / "l.json"))
    assert rc == 2 and "bandz" in err and "command line" in err


@pytest.mark.slow
def test_unknown_scene_lists_known(tmp_path):
    rc, out, err = _run("play", str(ROOT / "recordings" / "sample"), "--scene", "castle",
                        "--headless", "--out", str(tmp_path))
    assert rc == 2 and "castle" in err and "shop" in err


@pytest.mark.slow
def test_synth_list_names_the_seven_and_the_emitter_sequence():
    rc, out, err = _run("synth", "--list")
    assert rc == 0
    names = out.split()
    assert names == ["static", "light-move", "cam-move", "both-move", "dynamic", "handheld",
                     "light-switch", "emitter"]


@pytest.mark.parametrize("argv,option", [
    (["synth", "static", "OUT", "--frames", "0"], "--frames"),
    (["synth", "static", "OUT", "--size", "4x48"], "--size"),
    (["synth", "static", "OUT", "--size", "640by480"], "--size"),
    (["synth", "static", "OUT", "--seed", "-1"], "--seed"),
    (["eval", "--frames", "0"], "--frames"),  # 0 used to mean the default: a full evaluation
    (["eval", "--budget-ms", "-5"], "--budget-ms"),
    (["eval", "--size", "0x0"], "--size"),
    (["estimate", "REC", "--frames", "-3"], "--frames"),  # used to run no frame and write a JSON
    (["track", "REC", "--frames", "0"], "--frames"),
    (["play", "REC", "--start", "-1"], "--start"),
    (["demo", "--frames", "two"], "--frames"),
    (["record", "OUT", "--frames", "0"], "--frames"),
    (["estimate", "REC", "--depth-scale", "nan"], "--depth-scale"),
])
def test_bad_numbers_stop_before_running(argv, option, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert f"argument {option}" in last and argv[argv.index(option) + 1] in last, err


def test_good_numbers_parse():
    from app.cli import build_parser

    a = build_parser().parse_args(["synth", "static", "OUT", "--frames", "1", "--size", "8X8",
                                   "--seed", "0"])
    assert (a.frames, a.size, a.seed) == (1, (8, 8), 0)
    a = build_parser().parse_args(["eval", "--budget-ms", "150", "--size", "320x240"])
    assert (a.budget_ms, a.size, a.frames) == (150.0, (320, 240), None)


def test_eval_results_flag(capsys):
    """`--results` writes the tables into docs/RESULTS.md; the old `--readme` is gone."""
    from app.cli import build_parser

    assert build_parser().parse_args(["eval", "--results"]).results
    assert not build_parser().parse_args(["eval"]).results
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["eval", "--readme"])
    assert e.value.code == 2


def test_track_report_counts_not_arrays():
    import numpy as np

    from app.commands.track import track_report

    summary = {
        "frames": 4, "states": {"initial": 1, "tracking": 2, "lost": 1},
        "ok": np.array([True, True, False, True]), "reasons": [None, None, "too few points", None],
        "poses": np.zeros((4, 4, 4)), "timestamps": np.zeros(4), "ms": {"track": 1.0},
        "ms_mean": {"track": 1.5}, "memory_bytes": 3 * 2**20, "blocks": 7, "mesh_ms": 12.0,
        "reconstruction": object(),
    }
    r = track_report(summary, start=10, traj="t.txt", mesh="m.ply")
    assert r["lost"] == "1: 12 (too few points)"
    assert r["memory_mib"] == 3.0 and r["blocks"] == 7
    assert r["trajectory"] == "t.txt (3 poses, TUM)" and r["mesh"] == "m.ply (12 ms to extract)"
    assert not {"poses", "timestamps", "reconstruction", "ok", "reasons"} & set(r)
    assert "anchored" not in r
    assert track_report({**summary, "anchored": 2, "anchors": 1})["anchored"] == "2 of 4 frames (1 depth anchors kept)"
    assert track_report({**summary, "ok": np.ones(4, bool)})["lost"] == "none"
    assert "trajectory" not in track_report(summary)


@pytest.mark.slow
def test_track_prints_a_summary(tmp_path):
    rc, out, err = _run("track", str(ROOT / "recordings" / "sample"), "--frames", "2",
                        "--out", str(tmp_path / "t.txt"))
    assert rc == 0, err
    assert "frames: 2" in out and "lost: none" in out and "(2 poses, TUM)" in out, out
    assert "[[" not in out and "object at" not in out, out  # no arrays, no reprs
    assert "Open3D WARNING" not in out + err
    assert len((tmp_path / "t.txt").read_text().splitlines()) == 2


@pytest.mark.slow
def test_a_bad_frame_is_one_line_naming_what_was_kept(synth_seq, tmp_path):
    import shutil

    d = tmp_path / "cut"
    shutil.copytree(synth_seq("static", frames=6, size=(160, 120)), d)
    png = d / "depth" / "000004.png"
    png.write_bytes(png.read_bytes()[:300])
    rc, out, err = _run("estimate", str(d), "--out", str(tmp_path / "l.json"))
    assert rc == 2
    last = err.strip().splitlines()[-1]  # the lines before it are the progress bar's
    assert last.startswith("probeless estimate: frame 4: cannot decode depth image"), err
    assert last.endswith(f'the 4 frames before it are in {tmp_path / "l.json"} ("complete": false)'), err


def test_interrupt_and_error_lines_carry_the_notes():
    from app.errors import one_line as _with_notes

    e = KeyboardInterrupt()
    e.add_note("the 12 frames before it are in t.txt (12 poses)")
    assert _with_notes(e, "interrupted") == "interrupted; the 12 frames before it are in t.txt (12 poses)"
    assert _with_notes(ValueError("frame 3: bad")) == "frame 3: bad"


@pytest.mark.slow
@pytest.mark.parametrize("display", [None, ":86"])  # none set / set but nothing listens there
def test_live_without_a_display_is_one_line(display):
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if display:
        env["DISPLAY"] = display
    p = subprocess.run([sys.executable, "-m", "app.cli", "live", "--sensor",
                        str(ROOT / "recordings" / "sample")], cwd=ROOT, capture_output=True,
                       text=True, timeout=120, env=env)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("probeless live: the live window"), p.stderr
    assert "probeless play REC --headless" in lines[0] and "xvfb-run" in lines[0]
    if display:
        assert f"display '{display}'" in lines[0] and "Failed to open display" in lines[0]
    else:
        assert "DISPLAY and WAYLAND_DISPLAY are not set" in lines[0]


@pytest.mark.slow
def test_an_output_path_that_is_a_file_is_one_line(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    rc, out, err = _run("play", str(ROOT / "recordings" / "sample"), "--headless", "--frames", "1",
                        "--out", str(f))
    assert rc == 2
    lines = err.strip().splitlines()
    assert lines[-1] == f"probeless play: --out {f} is a file; give a folder", err
    assert "Traceback" not in err


def test_os_errors_read_as_path_and_reason():
    from app.errors import one_line as _with_notes

    assert _with_notes(NotADirectoryError(20, "Not a directory", "/x/frames")) == "/x/frames: not a directory"
    assert _with_notes(FileNotFoundError("recording.json is missing")) == "recording.json is missing"


def test_name_lists_check_every_name():
    import argparse

    from app import args as argtypes

    parse = argtypes.names(("static", "cam-move"), "sequence")
    assert parse("static, cam-move") == ["static", "cam-move"]
    for bad in ("static,foo", "", ","):
        with pytest.raises(argparse.ArgumentTypeError, match="known: static, cam-move"):
            parse(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="'foo'"):
        parse("static,foo")


@pytest.mark.slow
@pytest.mark.parametrize("script,argv,option", [
    ("bench_accuracy.py", ["--frames", "0"], "--frames"),
    ("bench_accuracy.py", ["--methods", "RM,FAST"], "--methods"),
    ("bench_accuracy.py", ["--sequences", "static,kitchen"], "--sequences"),
    ("bench_accuracy.py", ["--ray-length", "-1"], "--ray-length"),
    ("bench_light.py", ["--size", "160"], "--size"),
    ("bench_sweep.py", ["--albedo", "blue"], "--albedo"),
    ("bench_live.py", ["--modes", "serial,fast"], "--modes"),
    ("bench_synth.py", ["--names", "nope"], "--names"),
])
def test_benchmarks_check_their_arguments(script, argv, option):
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *argv], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert f"argument {option}" in last and "Traceback" not in p.stderr, p.stderr


@pytest.mark.slow
def test_a_device_that_is_not_there_is_one_line(tmp_path):
    import open3d.core as o3c

    if o3c.cuda.is_available():  # pragma: no cover - only on CUDA builds
        pytest.skip("this Open3D has CUDA: asking for it is not an error")
    rc, out, err = _run("estimate", "recordings/sample", "--frames", "1", "--out",
                        str(tmp_path / "l.json"), "--set", "reconstruction.device=CUDA:0")
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "reconstruction.device" in lines[0] and "CUDA" in lines[0], err


def test_live_reads_a_recording_with_the_given_intrinsics(monkeypatch, tmp_path):
    import json
    from dataclasses import replace

    from app.commands import live
    from core.io.recordings import open_recording

    seen = {}
    monkeypatch.setattr(live, "has_display", lambda: True)
    monkeypatch.setattr(live, "run_window", lambda cfg, source, **kw: seen.update(intr=source.intrinsics))
    rec = ROOT / "recordings" / "sample"
    intr = replace(open_recording(rec).intrinsics, fx=300.0, fy=301.0)
    (tmp_path / "intr.json").write_text(json.dumps(intr.to_open3d_json()))
    assert main(["live", "--sensor", str(rec), "--intrinsics", str(tmp_path / "intr.json")]) == 0
    assert (seen["intr"].fx, seen["intr"].fy) == (300.0, 301.0)
