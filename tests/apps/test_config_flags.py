"""apps.config_flags: one flag per config setting, preset defaults, types."""

from __future__ import annotations

import argparse

import pytest

from apps.config_flags import add_config_flags, config_from_args, flag_name
from recon.config import leaf_fields, preset_config


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="t")
    add_config_flags(p)
    return p


def test_no_flags_give_the_preset():
    p = _parser()
    assert config_from_args(p.parse_args([])) == preset_config("fast")
    assert config_from_args(p.parse_args(["--preset", "quality"])) == preset_config("quality")


def test_every_setting_has_a_flag_that_sets_it():
    p = _parser()
    settings = [x for x in leaf_fields() if "help" in x.field.metadata]
    flags = {a for action in p._actions for a in action.option_strings}
    for leaf in settings:
        assert flag_name(leaf.field) in flags, leaf.path
    argv = ["--seed", "3", "--no-report", "--auto-masks", "--no-bank", "--method", "nearest",
            "--frame", "global", "--wisps", "0", "--no-penetration", "--lr-strands", "0.5",
            "--dense-resolution", "24", "32", "--candidates", "7", "--preset", "quality"]  # fmt: skip
    cfg = config_from_args(p.parse_args(argv))
    assert cfg.run.seed == 3 and cfg.densify.refine.seed == 3
    assert not cfg.run.report and cfg.run.auto_masks and not cfg.steps.bank
    assert cfg.densify.upsample == "nearest" and cfg.densify.upsample_frame == "global"
    assert cfg.densify.refine.wisps == 0 and not cfg.densify.refine.penetration
    assert cfg.steps.lr_strands == 0.5 and cfg.dense.dense_resolution == (24, 32)
    assert cfg.steps.candidates == 7 and cfg.steps.hairstyle_steps == 150  # quality's


def test_help_shows_each_presets_default():
    text = _parser().format_help()
    assert "(default 64; quality 256)" in text
    assert "--no-report" in text and "--dense-resolution ROWS COLS" in text
    assert "densify.refine settings" in text


def test_bad_values_fail_in_argparse_or_in_validation(capsys):
    p = _parser()
    with pytest.raises(SystemExit):
        p.parse_args(["--method", "bicubic"])
    with pytest.raises(SystemExit):
        p.parse_args(["--candidates", "many"])
    from prior import GroomfitError

    with pytest.raises(GroomfitError, match="hairstyle-steps"):
        config_from_args(p.parse_args(["--hairstyle-steps", "-1"]))
