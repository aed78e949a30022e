"""recon.config: presets, settings by leaf name, validation of every part."""

from __future__ import annotations

import dataclasses

import pytest

from prior import GroomfitError
from prior.refine import RefineConfig
from recon.config import PRESETS, FitConfig, leaf_fields, preset_config


def test_presets_set_their_leaves_over_the_defaults():
    fast, quality = preset_config("fast"), preset_config("quality")
    assert fast == FitConfig().validate()
    assert quality.steps.candidates == PRESETS["quality"]["candidates"] == 256
    assert quality.objective.point_stride == 2 and quality.dense.dense_steps == 60
    assert quality.run == fast.run and quality.densify == fast.densify
    # a value given beats the preset's
    assert preset_config("quality", candidates=5).steps.candidates == 5


def test_values_by_leaf_name_reach_the_nested_part():
    cfg = preset_config(
        "fast", wisps=0, lr_strands=0.1, dense_resolution=(24, 32), mode="hairstyle"
    )
    assert cfg.densify.refine.wisps == 0 and cfg.steps.lr_strands == 0.1
    assert cfg.dense.dense_resolution == (24, 32) and cfg.run.mode == "hairstyle"
    whole = RefineConfig(noise=0.0, wisps=3)
    assert preset_config("fast", refine=whole).densify.refine.wisps == 3
    with pytest.raises(GroomfitError, match="unknown setting.*bogus"):
        preset_config("fast", bogus=1)


def test_the_refinement_follows_the_run_seed():
    assert preset_config("fast", seed=7).densify.refine.seed == 7
    assert preset_config("fast", seed=7, refine=RefineConfig()).densify.refine.seed == 7
    cfg = FitConfig(run=dataclasses.replace(FitConfig().run, seed=3))
    assert cfg.densify.refine.seed == 3
    assert cfg.with_values(seed=4).densify.refine.seed == 4


def test_leaf_names_are_unique_and_documented():
    settings = [x for x in leaf_fields() if "help" in x.field.metadata]
    names = [x.path[-1] for x in settings]
    assert len(names) == len(set(names)) > 35
    others = {x.path for x in leaf_fields()} - {x.path for x in settings}
    assert others == {
        ("preset",),
        ("densify", "refine", "seed"),
        ("densify", "refine", "resolution"),
    }
    assert all(x.field.metadata["help"].strip() for x in settings)


def test_to_dict_round_trips_through_json_types():
    d = preset_config("quality", dense_resolution=(24, 32)).to_dict()
    assert d["dense"]["dense_resolution"] == [24, 32]
    assert d["steps"]["candidates"] == 256 and d["densify"]["refine"]["resolution"] == [216, 288]


@pytest.mark.parametrize(
    "values, match",
    [
        ({"mode": "magic"}, "mode"),
        ({"mode": "points"}, "--prior none"),
        ({"prior": "magic"}, "unknown prior 'magic'"),
        ({"upsample": "bicubic"}, "upsample must be one of"),
        ({"upsample_frame": "world"}, "upsample must be one of"),
        ({"detail_sigma": -0.01}, "detail-sigma"),
        ({"device": "foo"}, "unknown device"),
        ({"seed": -1}, "seed"),
        ({"max_image_size": 16}, "max image size"),
        ({"checkpoint_every": 0}, "checkpoint-every"),
        ({"point_stride": 34}, "point stride"),
        ({"coverage_pixels": 0}, "coverage-pixels"),
        ({"outside_weight": -0.1}, "outside-weight"),
        ({"orientation_sigma": -1.0}, "orientation-sigma"),
        ({"anchor_weight": float("nan")}, "anchor-weight"),
        ({"candidate_coverage_weight": -1.0}, "candidate-coverage-weight"),
        ({"view_weights": "median"}, "view weights must be one of agreement, loss"),
        ({"candidates": -1}, "candidates"),
        ({"hairstyle_steps": -2}, "hairstyle-steps"),
        ({"lr_strands": -1.0}, "lr-strands"),
        ({"prune_outside": -0.5}, "prune-outside"),
        ({"dense_knots": 0}, "dense fit"),
        ({"lr_dense": -1.0}, "lr-dense"),
        ({"carve": 1.5}, "carve"),
        ({"snap_steps": -1}, "snap-steps"),
        ({"lr_snap": -1.0}, "lr-snap"),
        ({"wisps": -1}, "wisps"),
        ({"export_frame": "world"}, "export frame"),
    ],
)
def test_bad_values_are_refused_with_their_name(values, match):
    with pytest.raises(GroomfitError, match=match):
        preset_config("fast", **values)


def test_unknown_preset():
    with pytest.raises(GroomfitError, match="preset"):
        preset_config("slow")
    with pytest.raises(GroomfitError, match="preset"):
        FitConfig(preset="slow").validate()
