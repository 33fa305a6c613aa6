"""Bad input, as a hostile user gives it: every case ends in one line naming the file, frame or key
(exit status 2) before any work is lost, or completes and says what it could not do; a randomised
corruption of a recording's frames always ends complete or with one line and valid partial
outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from tests.conftest import ROOT

SAMPLE = ROOT / "recordings" / "sample"


def _messages(err: str) -> list[str]:
    """stderr without the progress bars: the lines a person reads."""
    lines = err.replace("\r", "\n").splitlines()
    return [ln for ln in lines if ln.strip() and "%|" not in ln]


def _copy(tmp_path: Path, name="rec") -> Path:
    dst = tmp_path / name
    shutil.copytree(SAMPLE, dst)
    return dst


def _zero_depth(rec: Path, frames) -> None:
    for i in frames:
        p = rec / "depth" / f"{i:06d}.png"
        cv2.imwrite(str(p), np.zeros_like(cv2.imread(str(p), cv2.IMREAD_UNCHANGED)))


def _binary(tmp_path: Path) -> Path:
    p = tmp_path / "binary.dat"
    p.write_bytes(bytes(range(256)) * 4)
    return p


def _meta_fx(rec: Path, fx: float) -> None:
    m = json.loads((rec / "meta.json").read_text())
    m["intrinsics"]["intrinsic_matrix"][0] = fx
    (rec / "meta.json").write_text(json.dumps(m))


# (id, set-up -> argv, what the one line must contain)
CASES = [
    ("binary --config", lambda t: ["estimate", str(SAMPLE), "--config", str(_binary(t))],
     ["binary.dat", "not a text file"]),
    ("binary --scene", lambda t: ["estimate", str(SAMPLE), "--scene", str(_binary(t))],
     ["binary.dat", "not a text file"]),
    ("binary --intrinsics", lambda t: ["estimate", str(SAMPLE), "--intrinsics", str(_binary(t))],
     ["binary.dat", "not a text file"]),
    ("binary meta.json", lambda t: (_copy(t).joinpath("meta.json").write_bytes(bytes(range(256))),
                                    ["estimate", str(t / "rec")])[1], ["meta.json", "not a text file"]),
    ("absurd focal length", lambda t: (_meta_fx(_copy(t), 1e9), ["play", str(t / "rec"), "--headless",
                                                                 "--out", str(t / "o")])[1],
     ["meta.json", "fx=1e+09", "implausible"]),
    ("sub-millimetre voxels", lambda t: ["estimate", str(SAMPLE), "--set",
                                         "reconstruction.voxel_size=1e-5"], ["voxel_size", "1 mm"]),
    ("--out is a folder", lambda t: ["estimate", str(SAMPLE), "--out", str(t)], ["--out", "folder"]),
    ("--out under a file", lambda t: ((t / "f").write_text("x"),
                                      ["estimate", str(SAMPLE), "--out", str(t / "f" / "l.json")])[1],
     ["is a file, not a folder"]),
    ("track --mesh under a file", lambda t: ((t / "f").write_text("x"),
                                             ["track", str(SAMPLE), "--mesh", str(t / "f" / "m.ply")])[1],
     ["--mesh", "is a file, not a folder"]),
    ("track --mesh unknown format", lambda t: ["track", str(SAMPLE), "--mesh", str(t / "m.xyz")],
     ["--mesh", ".ply"]),
    ("play --out is a file", lambda t: ((t / "f").write_text("x"),
                                        ["play", str(SAMPLE), "--headless", "--out", str(t / "f")])[1],
     ["--out", "is a file"]),
    ("export-web of a recording", lambda t: ["export-web", str(SAMPLE), "--out", str(t / "w")],
     ["light.json", "ground-truth light", "probeless estimate"]),
    ("export-web, frames not objects", lambda t: ((t / "l.json").write_text('{"frames": [1, 2]}'),
                                                  ["export-web", str(t / "l.json"), "--out", str(t / "w")])[1],
     ["l.json", "frame 1", "not an object"]),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_before_any_frame(case, tmp_path, capsys, monkeypatch):
    name, make, words = case
    monkeypatch.chdir(tmp_path)  # outputs that are not given land here, not in the repository
    argv = make(tmp_path)
    rc = main(argv)
    err = capsys.readouterr().err
    lines = _messages(err)
    assert rc == 2, err
    assert len(lines) == 1 and all(w in lines[0] for w in words), lines
    assert "frame/s" not in err  # stopped before the first frame: nothing computed, nothing lost
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow
def test_a_camera_that_starts_covered_is_tracked_once_it_sees(tmp_path, capsys):
    rec = _copy(tmp_path)
    _zero_depth(rec, range(3))
    out = tmp_path / "l.json"
    assert main(["estimate", str(rec), "--frames", "8", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["complete"] is True and doc["usable"] is True and len(doc["frames"]) == 8
    assert doc["frames"][-1]["state"] == "tracking" and not doc["frames"][-1]["fallback"]


@pytest.mark.slow
def test_a_run_that_never_sees_is_complete_but_not_usable_and_says_so(tmp_path, capsys):
    rec = _copy(tmp_path)
    _zero_depth(rec, range(24))
    out = tmp_path / "l.json"
    assert main(["estimate", str(rec), "--frames", "4", "--out", str(out)]) == 0
    lines = _messages(capsys.readouterr().err)
    doc = json.loads(out.read_text())
    assert doc["complete"] is True and doc["usable"] is False and doc["unusable"]
    assert any(ln.startswith("probeless estimate: warning: ") and '"usable": false' in ln
               for ln in lines), lines


def test_recording_warnings_are_one_line_each(tmp_path, capsys):
    rec = _copy(tmp_path)
    (rec / "color" / "000001.png").unlink()
    assert main(["estimate", str(rec), "--frames", "3", "--out", str(tmp_path / "l.json")]) == 0
    lines = _messages(capsys.readouterr().err)
    warn = [ln for ln in lines if "warning" in ln]
    assert warn and warn[0].startswith("probeless estimate: warning: ") and "000001.png" in warn[0]
    assert not any(".py:" in ln for ln in lines)  # no Python source path and code line


def test_a_preset_written_in_lower_case_is_named_as_the_registry_names_it(tmp_path):
    out = tmp_path / "l.json"
    assert main(["estimate", str(SAMPLE), "--frames", "1", "--method", "rm", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["method"] == "RM"


@pytest.mark.slow
def test_a_folder_with_an_earlier_run_holds_only_this_run_afterwards(tmp_path):
    out = tmp_path / "o"
    (out / "frames").mkdir(parents=True)
    (out / "frames" / "000006.png").write_bytes(b"an earlier run's frame")
    (out / "light.json").write_text("{}")
    (out / "notes.txt").write_text("the user's own file")
    assert main(["play", str(SAMPLE), "--headless", "--out", str(out), "--frames", "3"]) == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["000000.png", "000002.png"]
    assert (out / "notes.txt").read_text() == "the user's own file"  # not play's: not touched
    assert len(json.loads((out / "light.json").read_text())["frames"]) == 3
    assert json.loads((out / "summary.json").read_text())["frames"] == 3


# -------------------------------------------------------------------------------------------
# randomised corruption of a recording's frames

def _corrupt(path: Path, how: str, rng: np.random.Generator) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: int(rng.integers(1, len(data) - 1))])
    elif how == "zero bytes":
        path.write_bytes(b"")
    elif how == "random bytes":
        path.write_bytes(rng.integers(0, 256, len(data), dtype=np.uint8).tobytes())
    elif how == "wrong size":
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2),
                                          interpolation=cv2.INTER_NEAREST))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_corrupted_frames_end_complete_or_in_one_line_with_valid_partial_outputs(seed, tmp_path,
                                                                                 capsys):
    rng = np.random.default_rng(seed)
    rec = _copy(tmp_path)
    n = 8
    bad = sorted(rng.choice(np.arange(1, n), size=int(rng.integers(1, 3)), replace=False))
    for i in bad:
        kind = str(rng.choice(["color", "depth"]))
        how = str(rng.choice(["truncate", "zero bytes", "random bytes", "wrong size"]))
        _corrupt(rec / kind / f"{i:06d}.png", how, rng)
    cmd = str(rng.choice(["estimate", "play"]))
    out = tmp_path / "out"
    argv = ([cmd, str(rec), "--frames", str(n)]
            + (["--out", str(out / "l.json")] if cmd == "estimate" else ["--headless", "--out", str(out)]))
    rc = main(argv)
    lines = [ln for ln in _messages(capsys.readouterr().err) if "warning" not in ln]
    light = out / "l.json" if cmd == "estimate" else out / "light.json"
    doc = json.loads(light.read_text())
    if rc == 0:
        assert doc["complete"] is True and len(doc["frames"]) == n
    else:
        assert rc == 2 and len(lines) == 1, lines
        first = bad[0]
        assert f"frame {first}" in lines[0] and "complete\": false" in lines[0], lines
        assert doc["complete"] is False and doc["stopped"]
        assert [f["index"] for f in doc["frames"]] == list(range(first))
        if cmd == "play":
            cap = cv2.VideoCapture(str(out / "ar.mp4"))
            shown = 0
            while cap.read()[0]:
                shown += 1
            assert shown == first
