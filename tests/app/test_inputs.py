"""app.inputs.load_cfg: where the configuration's schedule comes from."""

from __future__ import annotations

import argparse

import pytest

from app.cli import build_parser
from app.inputs import load_cfg
from core.config import DEFAULT_LIVE_SCHEDULE
from core.errors import ConfigError


def _cfg(*argv):
    return load_cfg(build_parser().parse_args(list(argv)))


@pytest.mark.parametrize("command", [["play", "REC"], ["demo"], ["live"]])
def test_live_commands_default_to_the_live_schedule(command):
    assert DEFAULT_LIVE_SCHEDULE != "every-frame"
    assert _cfg(*command).schedule == DEFAULT_LIVE_SCHEDULE
    assert _cfg(*command, "--schedule", "every-frame").schedule == "every-frame"
    assert _cfg(*command, "--set", "schedule=alternate").schedule == "alternate"


def test_measuring_commands_keep_the_every_frame_loop():
    assert _cfg("estimate", "REC").schedule == "every-frame"
    assert _cfg("track", "REC").schedule == "every-frame"


def test_a_config_file_schedule_is_kept(tmp_path):
    f = tmp_path / "my.toml"
    f.write_text('schedule = "stagger6"\n')
    assert _cfg("play", "REC", "--config", str(f)).schedule == "stagger6"
    f.write_text('method = "REG8"\n')
    assert _cfg("play", "REC", "--config", str(f)).schedule == DEFAULT_LIVE_SCHEDULE


def test_an_unknown_schedule_lists_the_known_ones():
    with pytest.raises(ConfigError, match="unknown schedule 'turbo'; known: every-frame, alternate"):
        load_cfg(argparse.Namespace(schedule="turbo", set=[], config=None, method=None))
