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


def test_missing_recording_is_one_line():
    rc, out, err = _run("play", "/nonexistent/rec", "--headless", "--out", "/tmp/x")
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "/nonexistent/rec" in lines[0] and "TUM" in lines[0]


def test_eval_from_an_empty_cache_is_one_line(tmp_path):
    rc, out, err = _run("eval", "--from-cache", "--out", str(tmp_path / "none"))
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no cached run for static/uniform/RM" in lines[0], err


def test_unknown_preset_lists_known(tmp_path):
    rc, out, err = _run("estimate", str(ROOT / "recordings" / "sample"), "--method", "FAST",
                        "--out", str(tmp_path / "l.json"))
    assert rc == 2
    assert "FAST" in err and "ART4" in err and "RM" in err
    assert len(err.strip().splitlines()) == 1


def test_bad_config_key_names_it(tmp_path):
    rc, out, err = _run("estimate", str(ROOT / "recordings" / "sample"), "--set",
                        "light.bandz=3", "--out", str(tmp_path / "l.json"))
    assert rc == 2 and "bandz" in err and "command line" in err


def test_unknown_scene_lists_known(tmp_path):
    rc, out, err = _run("play", str(ROOT / "recordings" / "sample"), "--scene", "castle",
                        "--headless", "--out", str(tmp_path))
    assert rc == 2 and "castle" in err and "shop" in err


def test_synth_list_names_seven():
    rc, out, err = _run("synth", "--list")
    assert rc == 0
    names = out.split()
    assert names == ["static", "light-move", "cam-move", "both-move", "dynamic", "handheld",
                     "light-switch"]
