"""prior.synth.dataset: quantised displacements, building, loading and resuming a
dataset, and its errors."""

import json

import numpy as np
import pytest

from prior import GroomfitError
from prior.synth import generate
from prior.synth.dataset import (
    TEST_SEED_BASE,
    build_dataset,
    load_split,
    quantise_displacements,
    read_manifest,
    rebuild_strands,
)


def test_quantised_displacements_do_not_accumulate_error():
    rng = np.random.default_rng(0)
    pts = np.cumsum(rng.normal(0, 0.004, size=(50, 100, 3)), axis=1) + 0.1
    back = rebuild_strands(pts[:, 0], quantise_displacements(pts))
    assert np.abs(back - pts).max() < 1e-5  # about half a float16 step of a displacement
    # equal steps round the same way every time: plain float16 drifts, ours does not
    line = 0.1 + np.arange(100)[None, :, None] * np.array([0.00313, -0.00471, 0.00107])
    drift = np.abs(
        rebuild_strands(line[:, 0], np.diff(line, axis=1).astype(np.float16)) - line
    ).max()
    ours = np.abs(rebuild_strands(line[:, 0], quantise_displacements(line)) - line).max()
    assert ours < 1e-5 < drift


def test_build_load_and_resume(tmp_path, head):
    out = tmp_path / "ds"
    m = build_dataset(
        out, per_category=2, test_per_category=1, extra_roots=20, categories=["bob", "undercut"]
    )
    assert m["splits"] == {"train": 2, "test": 1}
    train = load_split(out, "train")
    assert train.strands.shape == (4, head.scalp((24, 32)).num_roots, 100, 3)
    assert list(train.category) == ["bob", "bob", "undercut", "undercut"]
    test = load_split(out, "test")
    assert list(test.seeds) == [TEST_SEED_BASE, TEST_SEED_BASE]
    # the stored strands are the generator's strands
    g = generate("undercut", 1, roots="guide", head=head)
    i = 3
    assert train.present[i].sum() == len(g.strands) and train.baldness[i].sum() == g.baldness.sum()
    np.testing.assert_allclose(
        train.strands[i][train.present[i]][:, 1:], g.strands.points.numpy()[:, 1:], atol=1e-5
    )
    with np.load(out / "train" / "bob.npz") as z:
        assert z["extra_displacements"].shape == (2, 20, 99, 3)
    # resuming keeps finished files untouched
    stamp = (out / "train" / "bob.npz").stat().st_mtime_ns
    build_dataset(out, per_category=2, test_per_category=1, categories=["bob", "undercut"])
    assert (out / "train" / "bob.npz").stat().st_mtime_ns == stamp


def test_dataset_errors(tmp_path):
    with pytest.raises(GroomfitError, match="no manifest.json"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(GroomfitError, match="broken manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(GroomfitError, match="not a version"):
        read_manifest(tmp_path)
    with pytest.raises(GroomfitError, match="unknown category"):
        build_dataset(tmp_path / "x", per_category=1, categories=["beehive"])


def test_categories_may_have_their_own_counts_and_mixed_grooms_load(tmp_path):
    out = tmp_path / "ds"
    m = build_dataset(out, per_category=1, test_per_category=0, categories=["bob"],
                      counts={"mixed": (3, 1)})  # fmt: skip
    assert m["categories"] == ["bob", "mixed"]
    assert m["counts"] == {"bob": {"train": 1, "test": 0}, "mixed": {"train": 3, "test": 1}}
    train = load_split(out, "train")
    assert list(train.category) == ["bob", "mixed", "mixed", "mixed"]
    assert list(load_split(out, "test").seeds) == [TEST_SEED_BASE]
    with np.load(out / "train" / "mixed.npz") as z:
        assert "length_scale" in list(z["param_names"])
    with pytest.raises(GroomfitError, match="unknown category"):
        build_dataset(tmp_path / "y", per_category=1, counts={"beehive": (1, 0)})


def test_validation_is_every_twentieth_training_seed_of_every_category():
    from prior.synth.dataset import SplitData, split_validation

    def split(cats, seeds):
        n = len(seeds)
        return SplitData(np.zeros((n, 2, 100, 3)), np.ones((n, 2), bool), np.zeros((n, 24, 32)),
                         np.array(cats), np.array(seeds), np.zeros((2, 2)))  # fmt: skip

    cats = ["bob"] * 40 + ["mixed"] * 60
    seeds = list(range(40)) + list(range(60))
    fit, val = split_validation(split(cats, seeds))
    assert list(val.seeds) == [19, 39, 19, 39, 59] and len(fit.seeds) == 95
    assert not set(zip(fit.category, fit.seeds, strict=True)) & set(
        zip(val.category, val.seeds, strict=True)
    )
    # a small split (no 20th seed) validates on each category's last groom
    fit, val = split_validation(split(["bob"] * 3 + ["lob"] * 2, [0, 1, 2, 0, 1]))
    assert (
        list(zip(val.category, val.seeds, strict=True)) == [("bob", 2), ("lob", 1)]
        and len(fit.seeds) == 3
    )
    # one groom per category: nothing to hold out
    fit, val = split_validation(split(["bob", "lob"], [0, 0]))
    assert len(fit.seeds) == len(val.seeds) == 2
