"""The vendored three.js: found in .cache/web/node_modules/three (scripts/setup.sh runs npm ci there
on app/web/package.json and its lock) and bundled into one classic script.

Browsers refuse ES modules on pages opened from file:// (the page's origin is opaque, so the module
request fails CORS), so a page that must open by a double click loads three.js as a classic script.
three 0.187 ships ES modules only: three.core.js (one `export { ... }` line at the end) and
three.module.js (one `import { ... } from './three.core.js'` line, one `export { ... } from
'./three.core.js'` line, its own `export { ... }` line at the end). `classic_bundle` wraps each in a
function that returns its exports (no name of one can clash with the other) and joins them as
`window.THREE`, the licence header kept.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from app.errors import UserError
from core.config import ROOT

#: the pinned version (app/web/package.json).
THREE_VERSION = json.loads((Path(__file__).with_name("package.json")).read_text())["dependencies"]["three"]
#: where scripts/setup.sh puts the npm package.
VENDOR_DIR = ROOT / ".cache" / "web" / "node_modules" / "three"

_EXPORT = re.compile(r"^export \{([^}]*)\};?\s*$", re.M)
_IMPORT_CORE = re.compile(r"^import \{([^}]*)\} from '\./three\.core\.js';\s*$", re.M)
_REEXPORT_CORE = re.compile(r"^export \{[^}]*\} from '\./three\.core\.js';\s*$", re.M)


def three_dir(root: Path | None = None) -> Path:
    """The vendored three package folder; UserError (one line, what to run) when it is missing or
    not the pinned version."""
    d = Path(root) if root is not None else VENDOR_DIR
    pkg = d / "package.json"
    if not pkg.is_file():
        raise UserError(f"three.js is not vendored ({d} missing): run scripts/setup.sh "
                        f"(npm ci of app/web/package.json into .cache/web)")
    version = json.loads(pkg.read_text()).get("version")
    if version != THREE_VERSION:
        raise UserError(f"{pkg}: three {version}, the page needs {THREE_VERSION}: run scripts/setup.sh")
    return d


def _names(spec: str) -> list[tuple[str, str]]:
    """'a, b as c' -> [(a, a), (b, c)] (local, exported)."""
    out = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        local, _, alias = part.partition(" as ")
        out.append((local.strip(), (alias or local).strip()))
    return out


def classic_bundle(core_src: str, module_src: str) -> str:
    """three.core.js and three.module.js sources -> one classic script defining window.THREE.
    ValueError when the sources do not have the shape described in the module docstring."""
    core_exports = _EXPORT.findall(core_src)
    mod_imports = _IMPORT_CORE.findall(module_src)
    mod_body = _REEXPORT_CORE.sub("", _IMPORT_CORE.sub("", module_src))
    mod_exports = _EXPORT.findall(mod_body)
    if len(core_exports) != 1 or len(mod_imports) != 1 or len(mod_exports) != 1:
        raise ValueError("three.js sources: expected one export list in three.core.js and one import "
                         "and one export list in three.module.js")
    if re.search(r"^\s*(import|export)\b", _EXPORT.sub("", core_src), re.M) or \
            re.search(r"^\s*(import|export)\b", _EXPORT.sub("", mod_body), re.M):
        raise ValueError("three.js sources: an import or export statement this bundler does not know")
    header = core_src[: core_src.find("*/") + 2] if core_src.lstrip().startswith("/**") else ""

    def ret(spec):
        return "return {" + ", ".join(f"{e}: {loc}" for loc, e in _names(spec)) + "};"

    params = "{" + ", ".join(f"{loc}: {e}" if loc != e else loc
                             for loc, e in ((e2, l2) for l2, e2 in _names(mod_imports[0]))) + "}"
    return "\n".join([
        header,
        f"/* three.js {THREE_VERSION} (three.core.js + three.module.js) as one classic script, "
        "made by probeless export-web */",
        "(function () {",
        "'use strict';",
        "const __core = (function () {",
        _EXPORT.sub("", core_src),
        ret(core_exports[0]),
        "})();",
        f"const __module = (function ({params}) {{",
        _EXPORT.sub("", mod_body),
        ret(mod_exports[0]),
        "})(__core);",
        "window.THREE = Object.freeze(Object.assign({}, __core, __module));",
        "})();",
        "",
    ])


def write_bundle(out: Path, root: Path | None = None) -> list[Path]:
    """three/three.js (the classic bundle) and three/LICENSE into folder `out`; returns the paths."""
    d = three_dir(root)
    build = d / "build"
    js = classic_bundle((build / "three.core.js").read_text(), (build / "three.module.js").read_text())
    dst = Path(out) / "three"
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "three.js").write_text(js)
    lic = d / "LICENSE"
    (dst / "LICENSE").write_text(lic.read_text() if lic.is_file() else "MIT, Copyright 2010-2026 three.js authors\n")
    return [dst / "three.js", dst / "LICENSE"]
