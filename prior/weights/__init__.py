"""Shipped weights (safetensors) and their manifest; loaders for each network.

``manifest.json`` maps a network name to its file, config, training data,
held-out metrics, sha256 and the command that reproduces it.
"""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file

from prior import GroomfitError

WEIGHTS_DIR = Path(__file__).resolve().parent


def read_metadata(path: str | Path) -> dict:
    """The groomfit metadata stored in a safetensors file."""
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except FileNotFoundError:
        raise GroomfitError(f"{path}: no such weights file") from None
    except Exception as e:  # safetensors raises its own error types for damaged files
        raise GroomfitError(f"{path}: not a safetensors weights file ({e})") from None
    if "groomfit" not in meta:
        raise GroomfitError(f"{path}: safetensors file without groomfit metadata")
    return json.loads(meta["groomfit"])


def _load(path: str | Path, network: str, build):
    meta = read_metadata(path)
    if meta.get("network") != network:
        raise GroomfitError(f"{path}: holds a {meta.get('network')!r}, not a {network!r}")
    model = build(meta["config"])
    model.load_state_dict(load_file(str(path)))
    return model.eval()


def load_strand_vae(path: str | Path | None = None):
    from prior.strand_vae import StrandVAE, StrandVAEConfig

    path = path or WEIGHTS_DIR / "strand_vae.safetensors"
    return _load(path, "strand-vae", lambda c: StrandVAE(StrandVAEConfig(**c)))


def load_hairstyle_vae(path: str | Path | None = None):
    from prior.hairstyle_vae import HairstyleVAE, HairstyleVAEConfig

    path = path or WEIGHTS_DIR / "hairstyle_vae.safetensors"
    return _load(path, "hairstyle-vae", lambda c: HairstyleVAE(HairstyleVAEConfig(**c)))
