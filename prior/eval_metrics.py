"""Strand reconstruction metrics of paper Sec. 4.2 (millimetres).

Positional error: mean distance between corresponding points of predicted
and ground-truth strands. Local error: mean distance between corresponding
displacements ``d_i = p_{i+1} - p_i``. Both are averaged per groom first,
then over grooms, so every groom counts the same.
"""

from __future__ import annotations

import numpy as np
import torch


def strand_errors_mm(pred: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-strand positional and local errors (mm) of ``(..., L, 3)`` strands in metres."""
    if pred.shape != gt.shape or pred.shape[-1] != 3:
        raise ValueError(
            f"pred {tuple(pred.shape)} and gt {tuple(gt.shape)} must both be (..., L, 3)"
        )
    pos = (pred - gt).norm(dim=-1).mean(-1) * 1000.0
    dp, dg = pred.diff(dim=-2), gt.diff(dim=-2)
    loc = (dp - dg).norm(dim=-1).mean(-1) * 1000.0
    return pos, loc


def per_groom_mean(values: np.ndarray, groom: np.ndarray) -> float:
    """Mean over grooms of the mean over each groom's strands."""
    values = np.asarray(values, dtype=np.float64)
    groom = np.asarray(groom)
    ids, inverse = np.unique(groom, return_inverse=True)
    sums = np.bincount(inverse, weights=values, minlength=len(ids))
    counts = np.bincount(inverse, minlength=len(ids))
    return float((sums / counts).mean())
