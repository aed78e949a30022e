"""Turning a finished run into weights: ``RUN/model.safetensors`` and, with
``ship``, ``prior/weights/<network>.safetensors`` plus its manifest entry."""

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
    network: str, model: torch.nn.Module, state: dict, run_dir, data_dir, ship: bool = False
) -> dict:
    """Write the run's best weights with their metadata; returns that metadata."""
    run_dir = Path(run_dir)
    data = read_manifest(data_dir)
    metrics = {k: float(v) for k, v in state["best_metrics"].items() if k != "val"}
    meta = {
        "network": network,
        "config": model.cfg.to_dict(),
        "metrics": metrics,
        "data": {k: data[k] for k in ("format", "version", "categories", "splits")},
        "steps": int(state["step"]),
        "minutes": round(state["seconds"] / 60, 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
        "command": "groomfit " + " ".join(sys.argv[1:]),
    }
    weights = run_dir / "model.safetensors"
    meta["sha256"] = save_weights(model, weights, meta)
    (run_dir / "model.json").write_text(json.dumps(meta, indent=2))
    info = {**meta, "weights": str(weights)}
    if ship:
        WEIGHTS_DIR.mkdir(exist_ok=True)
        name = f"{network.replace('-', '_')}.safetensors"
        shutil.copyfile(weights, WEIGHTS_DIR / name)
        manifest = json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {}
        manifest[network] = {"file": name, **meta, "sha256": sha256(WEIGHTS_DIR / name)}
        tmp = MANIFEST.with_suffix(".tmp")
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, MANIFEST)
        info["weights"] = str(WEIGHTS_DIR / name)
    return info
