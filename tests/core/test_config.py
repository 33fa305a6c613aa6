"""Config: precedence (defaults < user file < command line), errors naming key and file, the six
method presets with the docs/DESIGN.md section 3 parameters."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from core.config import (
    CONFIG_DIR,
    METHODS,
    PRESET_ORDER,
    Config,
    ConfigError,
    MethodConfig,
    get_method,
    load_config,
    load_method,
    parse_overrides,
    register_method,
)

# docs/DESIGN.md section 3: name -> (spacing n, adaptive, interleave k, rays N, max ray length m)
DESIGN_PRESETS = {
    "RM": (1, False, 1, 81, 0.10),
    "REG4": (4, False, 1, 81, 0.10),
    "REG8": (8, False, 1, 81, 0.10),
    "ART1": (1, True, 4, 81, 0.10),
    "ART4": (4, True, 4, 81, 0.10),
    "ART8": (8, True, 4, 81, 0.10),
}


def _toml(tmp_path: Path, text: str, name: str = "user.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", list(DESIGN_PRESETS))
def test_presets_match_design(name):
    m = get_method(name)
    assert isinstance(m, MethodConfig) and m.name == name
    assert (m.spacing, m.adaptive, m.interleave, m.rays, m.max_ray_length) == DESIGN_PRESETS[name]
    assert get_method(name.lower()) is m  # case-insensitive
    assert get_method(m) is m


def test_registry_holds_exactly_the_six():
    assert set(METHODS) == set(DESIGN_PRESETS) == set(PRESET_ORDER)
    assert sorted(p.stem for p in (CONFIG_DIR / "methods").glob("*.toml")) == sorted(DESIGN_PRESETS)
    with pytest.raises(ConfigError, match="unknown method preset 'ART5'"):
        get_method("ART5")


def test_defaults_file_equals_dataclass_defaults():
    """config/default.toml and the dataclass defaults say the same thing (one is not stale)."""
    assert load_config() == Config()


def test_precedence_defaults_user_cli(tmp_path):
    user = _toml(
        tmp_path,
        'method = "REG8"\n[light]\nbands = 3\nforgetting = 0.5\n[reconstruction]\nvoxel_size = 0.01\n',
    )
    base = load_config()
    assert base.light.bands == 4 and base.method == "ART4"
    u = load_config(user)
    assert (u.method, u.light.bands, u.light.forgetting, u.reconstruction.voxel_size) == (
        "REG8",
        3,
        0.5,
        0.01,
    )
    assert u.light.huber_delta == base.light.huber_delta  # untouched keys keep the defaults
    c = load_config(user, parse_overrides(["light.bands=2", "method=RM", "render.msaa=8"]))
    assert (c.method, c.light.bands, c.light.forgetting, c.render.msaa) == ("RM", 2, 0.5, 8)
    assert c.method_config is METHODS["RM"]
    # command line alone over defaults
    assert load_config(None, {"light": {"bands": 1}}).light.bands == 1


def test_parse_overrides_types():
    o = parse_overrides(
        [
            "light.bands=3",
            "method=RM",
            "reconstruction.device=CUDA:0",
            "light.ridge=[0,0,0,1]",
            'visibility.backend="tsdf"',
            "render.exposure=1.5",
        ]
    )
    assert o == {
        "light": {"bands": 3, "ridge": [0, 0, 0, 1]},
        "method": "RM",
        "reconstruction": {"device": "CUDA:0"},
        "visibility": {"backend": "tsdf"},
        "render": {"exposure": 1.5},
    }
    assert load_config(None, o).light.ridge == (0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ConfigError, match="command line: override 'bands' must be key=value"):
        parse_overrides(["bands"])


@pytest.mark.parametrize(
    "text, key",
    [
        ("[light]\nbandz = 3\n", "light.bandz"),
        ("[lihgt]\nbands = 3\n", "lihgt"),
        ("speed = 1\n", "speed"),
    ],
)
def test_unknown_key_names_key_and_file(tmp_path, text, key):
    user = _toml(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"user.toml: unknown key '{key}'"):
        load_config(user)


@pytest.mark.parametrize(
    "text, key",
    [
        ("[light]\nbands = 3.5\n", "light.bands"),
        ('[light]\nbands = "3"\n', "light.bands"),
        ("[light]\nbands = true\n", "light.bands"),
        ('[reconstruction]\nvoxel_size = "fine"\n', "reconstruction.voxel_size"),
        ("[reconstruction]\nvoxel_size = true\n", "reconstruction.voxel_size"),
        ("[reconstruction]\nvoxel_size = inf\n", "reconstruction.voxel_size"),
        ("[reconstruction]\nvoxel_size = nan\n", "reconstruction.voxel_size"),
        ("[light]\nridge = [1, 2, 3]\n", "light.ridge"),
        ("[render]\nmsaa = [4]\n", "render.msaa"),
        ("method = 4\n", "method"),
        ("light = 3\n", "light"),
    ],
)
def test_wrong_type_names_key_and_file(tmp_path, text, key):
    user = _toml(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"user.toml: key '{key}' must be"):
        load_config(user)


@pytest.mark.parametrize(
    "text, key",
    [
        ("[light]\nbands = 5\n", "bands"),
        ("[light]\nforgetting = 0\n", "forgetting"),
        ("[reconstruction]\nvoxel_size = -0.01\n", "voxel_size"),
        ("[reconstruction]\ndepth_min = 4.0\n", "depth_max"),
        ('[reconstruction]\ndevice = "TPU:0"\n', "device"),
        ('[visibility]\nbackend = "optix"\n', "backend"),
        ("[render]\nmsaa = 3\n", "msaa"),
    ],
)
def test_impossible_values_name_key_and_file(tmp_path, text, key):
    user = _toml(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"user.toml.*key '{key}'"):
        load_config(user)


def test_unknown_method_names_the_layer_that_set_it(tmp_path):
    user = _toml(tmp_path, 'method = "XYZ"\n')
    with pytest.raises(ConfigError, match=r"user.toml: key 'method' unknown method preset 'XYZ'"):
        load_config(user, {"light": {"bands": 2}})
    with pytest.raises(ConfigError, match=r"command line: key 'method'"):
        load_config(None, {"method": "XYZ"})
    with pytest.raises(ConfigError, match=r"command line: key 'light.bands' must be int"):
        load_config(None, {"light": {"bands": "x"}})


@pytest.mark.parametrize(
    "text, key",
    [
        ("spacing = 0\n", "spacing"),
        ("spacing = -4\n", "spacing"),
        ("rays = 81\ninterleave = 82\n", "interleave"),
        ("rays = 8\ninterleave = 16\n", "interleave"),
        ("interleave = 0\n", "interleave"),
        ("max_ray_length = -0.1\n", "max_ray_length"),
        ("max_ray_length = 0.0\n", "max_ray_length"),
        ("rays = 0\n", "rays"),
    ],
)
def test_method_impossible_values(tmp_path, text, key):
    p = _toml(tmp_path, text, "BAD.toml")
    with pytest.raises(ConfigError, match=rf"BAD.toml: key '{key}'"):
        load_method(p)
    with pytest.raises(ConfigError, match=rf"key '{key}'"):
        register_method(
            dataclasses.replace(load_method(_toml(tmp_path, "", "OK.toml")), **_kv(text))
        )


def _kv(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


def test_method_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"M.toml: unknown key 'spacnig'"):
        load_method(_toml(tmp_path, "spacnig = 4\n", "M.toml"))
    with pytest.raises(ConfigError, match=r"M.toml: key 'adaptive' must be bool"):
        load_method(_toml(tmp_path, "adaptive = 1\n", "M.toml"))
    m = load_method(_toml(tmp_path, "spacing = 2\n", "MINE.toml"))
    assert m.name == "MINE" and m.spacing == 2  # name defaults to the file stem


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"absent.toml: config file not found"):
        load_config(tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match=r"bad.toml: not valid TOML"):
        load_config(_toml(tmp_path, "[light\nbands=", "bad.toml"))
    with pytest.raises(ConfigError, match=r"cannot read config file"):
        load_config(tmp_path)  # a folder


def test_configs_are_frozen():
    c = load_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.light.bands = 2  # type: ignore[misc]
