"""GPU-free tests of the GLSL #include preprocessor (app/render/preprocess.py)."""

from __future__ import annotations

import pytest

from app.render.preprocess import SHADER_DIR, ShaderSourceError, preprocess, stage_sources


def write(p, text):
    p.write_text(text)
    return p


def test_include_nested_and_version_first(tmp_path):
    inc = tmp_path / "inc"
    inc.mkdir()
    write(inc / "a.glsl", '#include "b.glsl"\nfloat a() { return b(); }\n')
    write(inc / "b.glsl", "float b() { return 1.0; }\n")
    main = write(tmp_path / "main.glsl", '#version 330\n#include "a.glsl"\nvoid main() {}\n')
    src = preprocess(main, {"FOO": 3}, include_dirs=[inc])
    lines = src.text.splitlines()
    assert lines[0] == "#version 330"
    assert lines[1] == "#define FOO 3"
    assert lines.index("float b() { return 1.0; }") < lines.index("float a() { return b(); }")
    assert "#include" not in src.text
    # the line map points back at the files
    f, ln = src.locate(lines.index("float a() { return b(); }") + 1)
    assert f.endswith("a.glsl") and ln == 2
    assert src.locate(2) == ("<generated>", 0)


def test_circular_include_is_a_clear_error(tmp_path):
    write(tmp_path / "x.glsl", '#include "y.glsl"\n')
    write(tmp_path / "y.glsl", '#include "x.glsl"\n')
    main = write(tmp_path / "m.glsl", '#version 330\n#include "x.glsl"\n')
    with pytest.raises(ShaderSourceError, match=r"circular #include: m.glsl -> x.glsl -> y.glsl -> x.glsl"):
        preprocess(main, include_dirs=[])


def test_self_include_is_circular(tmp_path):
    main = write(tmp_path / "m.glsl", '#version 330\n#include "m.glsl"\n')
    with pytest.raises(ShaderSourceError, match="circular"):
        preprocess(main, include_dirs=[])


def test_missing_include_names_file_and_line(tmp_path):
    main = write(tmp_path / "m.glsl", '#version 330\n\n#include "nope.glsl"\n')
    with pytest.raises(ShaderSourceError, match=r'm.glsl:3: #include "nope.glsl" not found'):
        preprocess(main, include_dirs=[tmp_path])


def test_missing_shader_file(tmp_path):
    with pytest.raises(ShaderSourceError, match="not found"):
        preprocess(tmp_path / "absent.glsl")


def test_version_must_be_first_and_not_in_includes(tmp_path):
    bad = write(tmp_path / "bad.glsl", "// comment\n#version 330\n")
    with pytest.raises(ShaderSourceError, match="first line must be #version"):
        preprocess(bad, include_dirs=[])
    write(tmp_path / "v.glsl", "#version 330\n")
    main = write(tmp_path / "m.glsl", '#version 330\n#include "v.glsl"\n')
    with pytest.raises(ShaderSourceError, match="must not contain #version"):
        preprocess(main, include_dirs=[])


def test_pragma_once_and_malformed_include(tmp_path):
    write(tmp_path / "o.glsl", "#pragma once\nconst float K = 1.0;\n")
    main = write(tmp_path / "m.glsl", '#version 330\n#include "o.glsl"\n#include "o.glsl"\n')
    assert preprocess(main, include_dirs=[]).text.count("const float K") == 1
    bad = write(tmp_path / "b.glsl", "#version 330\n#include o.glsl\n")
    with pytest.raises(ShaderSourceError, match="malformed"):
        preprocess(bad, include_dirs=[])


def test_stage_split(tmp_path):
    main = write(
        tmp_path / "p.glsl",
        "#version 330\n#if defined VERTEX_SHADER\nvoid main(){}\n#endif\n"
        "#if defined FRAGMENT_SHADER\nout vec4 c; void main(){c=vec4(1);}\n#endif\n",
    )
    st = stage_sources(main, include_dirs=[])
    assert set(st) == {"vertex_shader", "fragment_shader"}
    assert st["vertex_shader"].text.splitlines()[1] == "#define VERTEX_SHADER"
    assert st["fragment_shader"].text.splitlines()[1] == "#define FRAGMENT_SHADER"
    no_vs = write(tmp_path / "q.glsl", "#version 330\nvoid main(){}\n")
    with pytest.raises(ShaderSourceError, match="VERTEX_SHADER"):
        stage_sources(no_vs, include_dirs=[])


def test_annotate_log_maps_lines(tmp_path):
    main = write(tmp_path / "m.glsl", "#version 330\nline2\nline3\n")
    src = preprocess(main, {"A": None}, include_dirs=[])
    # output line 4 is the file's line 3 (one define inserted)
    assert "m.glsl:3" in src.annotate_log("0:4(5): error: syntax error")


@pytest.mark.parametrize("path", sorted(SHADER_DIR.glob("*.glsl")), ids=lambda p: p.name)
def test_project_shaders_preprocess(path):
    """Every pass file has #version on line 1 and preprocesses into vertex + fragment stages."""
    assert path.read_text().splitlines()[0].startswith("#version")
    st = stage_sources(path)
    assert {"vertex_shader", "fragment_shader"} <= set(st)
