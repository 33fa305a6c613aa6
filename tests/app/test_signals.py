"""Stop signals end a run the way Ctrl-C does: SIGTERM (kill, docker stop, systemd, CI time-outs),
SIGHUP (a closed terminal) and SIGINT each leave closed, valid outputs holding the frames done so
far, the light JSON marked stopped with the reason, one line on stderr and exit status 128 + the
signal's number."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import cv2
import pytest

from tests.conftest import ROOT

SAMPLE = ROOT / "recordings" / "sample"


def _run_until(args, ready, timeout=120.0):
    """Start `probeless ARGS`, wait until `ready(stderr_so_far)`, return the process and a function
    that joins it and gives (rc, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "app.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    err: list[str] = []

    def read():
        for chunk in iter(lambda: p.stderr.read(64), ""):
            err.append(chunk)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t0 = time.monotonic()
    while not ready("".join(err)):
        if p.poll() is not None or time.monotonic() - t0 > timeout:
            p.kill()
            pytest.fail(f"the run ended or stalled before it was ready: {''.join(err)[-2000:]}")
        time.sleep(0.05)

    def finish():
        rc = p.wait(timeout=timeout)
        t.join(timeout=10)
        return rc, "".join(err)

    return p, finish


def _last_line(err: str) -> str:
    return err.replace("\r", "\n").strip().splitlines()[-1]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_play_stopped_by_a_signal_keeps_valid_outputs(tmp_path, sig):
    out = tmp_path / "play"
    p, finish = _run_until(["play", str(SAMPLE), "--headless", "--out", str(out)],
                           lambda err: "3/24" in err)
    p.send_signal(sig)
    rc, err = finish()
    assert rc == 128 + sig, err[-2000:]
    line = _last_line(err)
    word = {signal.SIGTERM: "terminated (SIGTERM)", signal.SIGHUP: "hung up (SIGHUP)",
            signal.SIGINT: "interrupted"}[sig]
    assert line.startswith(f"probeless play: {word}; the ") and str(out) in line, line
    assert "Traceback" not in err
    doc = json.loads((out / "light.json").read_text())
    assert doc["complete"] is False and doc["stopped"] == word
    n = len(doc["frames"])
    assert 3 <= n < 24
    cap = cv2.VideoCapture(str(out / "ar.mp4"))
    shown = 0
    while cap.read()[0]:
        shown += 1
    assert shown == n  # the video is closed and readable, one frame per frame done
    assert cv2.imread(str(out / "last.png")) is not None


@pytest.mark.slow
def test_estimate_stopped_by_sigterm_keeps_its_frames(tmp_path):
    out = tmp_path / "light.json"
    p, finish = _run_until(["estimate", str(SAMPLE), "--out", str(out)], lambda err: "3/24" in err)
    p.send_signal(signal.SIGTERM)
    rc, err = finish()
    assert rc == 128 + signal.SIGTERM, err[-2000:]
    assert _last_line(err).startswith("probeless estimate: terminated (SIGTERM); the ")
    doc = json.loads(out.read_text())
    assert doc["complete"] is False and doc["stopped"] == "terminated (SIGTERM)"
    assert 3 <= len(doc["frames"]) < 24
