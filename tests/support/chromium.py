"""Screenshots of a web page in Debian's headless Chromium, rendered by SwiftShader (no GPU)."""

import shutil
import subprocess

import cv2
import pytest


def screenshot(url: str, out_png, size: tuple[int, int], budget_ms: int = 8000):
    """The page at `url` rendered at `size` (w, h) after `budget_ms` of virtual time, as RGB uint8.

    Skips the test when Chromium is not installed.
    """
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium not installed (scripts/setup.sh installs Debian's chromium)")
    cmd = [exe, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--hide-scrollbars", "--no-first-run", f"--window-size={size[0]},{size[1]}",
           f"--virtual-time-budget={budget_ms}", f"--screenshot={out_png}", url]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert out_png.is_file(), f"chromium wrote no screenshot (rc {p.returncode}): {p.stderr[-2000:]}"
    return cv2.imread(str(out_png), cv2.IMREAD_COLOR)[..., ::-1]
