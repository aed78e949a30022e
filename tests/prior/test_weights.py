"""prior.weights: the shipped checkpoints match their manifest and stay small."""

import json

import pytest

from prior.weights import WEIGHTS_DIR

pytestmark = pytest.mark.skipif(
    not (WEIGHTS_DIR / "hairstyle_vae.safetensors").exists(), reason="no shipped weights yet"
)


def test_manifest_matches_the_files():
    from prior.train.loop import sha256

    manifest = json.loads((WEIGHTS_DIR / "manifest.json").read_text())
    for network in ("strand-vae", "hairstyle-vae"):
        entry = manifest[network]
        assert sha256(WEIGHTS_DIR / entry["file"]) == entry["sha256"]
        assert entry["metrics"] and entry["config"] and entry["data"]["categories"]
    assert sum(p.stat().st_size for p in WEIGHTS_DIR.glob("*.safetensors")) < 50e6
