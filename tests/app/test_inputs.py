"""app.inputs.load_cfg: where the configuration's schedule comes from."""

from __future__ import annotations

import argparse

import pytest

from app.cli import build_parser
from app.inputs import load_cfg
from core.errors import ConfigError


def _cfg(*argv):
    return load_cfg(build_parser().parse_args(list(argv)))


@pytest.mark.parametrize("command", [["play", "REC"], ["demo"], ["live"]])
def test_live_commands_take_a_schedule(command):
    assert _cfg(*command).schedule == "every-frame"  # config/default.toml's
    assert _cfg(*command, "--schedule", "Stagger3").schedule == "stagger3"
    assert _cfg(*command, "--set", "schedule=alternate").schedule == "alternate"
    # the option wins over --set
    assert _cfg(*command, "--set", "schedule=alternate", "--schedule", "stagger6").schedule == "stagger6"


def test_a_config_file_schedule_is_kept(tmp_path):
    f = tmp_path / "my.toml"
    f.write_text('schedule = "stagger6"\n')
    assert _cfg("play", "REC", "--config", str(f)).schedule == "stagger6"
    assert _cfg("estimate", "REC", "--config", str(f)).schedule == "stagger6"


def test_an_unknown_schedule_lists_the_known_ones():
    with pytest.raises(ConfigError, match="unknown schedule 'turbo'; known: every-frame, alternate"):
        load_cfg(argparse.Namespace(schedule="turbo", set=[], config=None, method=None))
    with pytest.raises(ConfigError, match="command line: key 'schedule' unknown schedule 'turbo'"):
        _cfg("play", "REC", "--set", "schedule=turbo")
