"""The classic-script bundle of three.js: the ES-module shape it expects, turned into one script
that defines window.THREE (checked with node on small modules, and on the vendored three.js)."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from app.errors import UserError
from app.web import vendor

CORE = """/**
 * @license
 * test
 */
const _hidden = 2;
function add(a, b) { return a + b + _hidden - 2; }
class Vec { constructor(x) { this.x = x; } }
export { Vec, add };
"""
MODULE = """import { Vec, add } from './three.core.js';
export { Vec } from './three.core.js';
const _hidden = 40;
function answer() { return add(_hidden, 2); }
export { answer };
"""


def _node_eval(js: str, expr: str, tmp_path) -> str:
    """Run the classic script in node with a `window` global; the JSON of `expr` afterwards."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not installed (scripts/setup.sh vendors three.js with npm, which brings it)")
    f = tmp_path / "bundle.js"
    f.write_text(js)
    prog = f"global.window = {{}}; require({json.dumps(str(f))}); console.log(JSON.stringify({expr}));"
    return subprocess.run([node, "-e", prog], capture_output=True, text=True, check=True,
                          timeout=60).stdout.strip()


def test_bundle_of_small_modules_runs_and_keeps_names_apart(tmp_path):
    js = vendor.classic_bundle(CORE, MODULE)
    assert js.startswith("/**\n * @license")  # the licence header kept
    out = json.loads(_node_eval(js, "[window.THREE.answer(), new window.THREE.Vec(3).x, "
                                    "Object.keys(window.THREE).sort()]", tmp_path))
    assert out == [42, 3, ["Vec", "add", "answer"]]


def test_bundle_rejects_an_unknown_shape():
    with pytest.raises(ValueError):
        vendor.classic_bundle(CORE.replace("export { Vec, add };", ""), MODULE)
    with pytest.raises(ValueError):
        vendor.classic_bundle(CORE + "export default add;\n", MODULE)


def test_missing_vendor_is_a_one_line_user_error(tmp_path):
    with pytest.raises(UserError, match="run scripts/setup.sh"):
        vendor.three_dir(tmp_path / "none")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "package.json").write_text('{"version": "0.150.0"}')
    with pytest.raises(UserError, match="0.150.0"):
        vendor.three_dir(tmp_path / "old")


def test_vendored_three_bundles(tmp_path):
    try:
        vendor.three_dir()
    except UserError as e:
        pytest.skip(f"three.js not vendored: {e}")
    out = vendor.write_bundle(tmp_path / "page")
    js = out[0].read_text()
    got = json.loads(_node_eval(js, "[window.THREE.REVISION, typeof window.THREE.WebGLRenderer, "
                                    "typeof window.THREE.LightProbe, typeof window.THREE.ShadowMaterial]", tmp_path))
    assert got == [vendor.THREE_VERSION.split(".")[1], "function", "function", "function"]
