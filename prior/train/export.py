"""Turning a finished run into weights: ``RUN/model.safetensors`` and, with
``ship``, ``prior/weights/[VARIANT/]<network>.safetensors`` plus its entry in
that folder's ``manifest.json`` (variant ``spatial``: the spatial strand-VAE
ablation and its hairstyle-VAE, the ``spatial-vae`` prior)."""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
from pathlib import Path

import torch

from prior.synth.dataset import read_manifest
from prior.train.loop import save_weights, sha256
from prior.weights import WEIGHTS_DIR

MANIFEST = WEIGHTS_DIR / "manifest.json"


def export_run(
    network: str,
    model: torch.nn.Module,
    state: dict,
    run_dir,
    data_dir,
    ship: bool = False,
    variant: str = "",
) -> dict:
    """Write the run's best weights with their metadata; returns that metadata.
    ``ship`` copies them into ``prior/weights/`` (``/variant`` when given)."""
    run_dir = Path(run_dir)
    data = read_manifest(data_dir)
    metrics = {k: float(v) for k, v in state["best_metrics"].items() if k != "val"}
    meta = {
        "network": network,
        "config": model.cfg.to_dict(),
        "metrics": metrics,
        "data": {
            k: data[k] for k in ("format", "version", "categories", "splits", "counts") if k in data
        },  # fmt: skip
        "metrics_split": state.get("metrics_split", "test"),
        "steps": int(state["step"]),
        "minutes": round(state["seconds"] / 60, 1),
    }
    return write_run_weights(run_dir, meta, lambda path, m: save_weights(model, path, m), ship,
                             variant)  # fmt: skip


def write_run_weights(run_dir: Path, meta: dict, save, ship: bool = False,
                      variant: str = "") -> dict:  # fmt: skip
    """Add the machine and command to ``meta``, write ``RUN/model.safetensors``
    with ``save(path, meta) -> sha256`` and ``RUN/model.json``; ``ship`` also
    copies the weights into ``prior/weights/``. Returns meta + ``weights`` (path)."""
    meta = {
        **meta,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
        "command": "groomfit " + " ".join(sys.argv[1:]),
    }
    weights = Path(run_dir) / "model.safetensors"
    meta["sha256"] = save(weights, meta)
    (Path(run_dir) / "model.json").write_text(json.dumps(meta, indent=2))
    info = {**meta, "weights": str(weights)}
    if ship:
        info["weights"] = str(ship_weights(weights, meta["network"], meta, variant))
    return info


def ship_weights(weights: Path, network: str, meta: dict, variant: str = "") -> Path:
    """Copy ``weights`` to ``prior/weights/[variant/]<network>.safetensors`` and
    record ``meta`` (+ file, sha256) under ``network`` in that folder's manifest."""
    folder = WEIGHTS_DIR / variant if variant else WEIGHTS_DIR
    folder.mkdir(exist_ok=True)
    name = f"{network.replace('-', '_')}.safetensors"
    shutil.copyfile(weights, folder / name)
    manifest_path = folder / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    manifest[network] = {"file": name, **meta, "sha256": sha256(folder / name)}
    tmp = manifest_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, manifest_path)
    return folder / name
