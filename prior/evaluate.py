"""``groomfit eval prior``: held-out metrics of the shipped prior (paper Sec. 4.2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from prior.eval_metrics import per_groom_mean
from prior.hairstyle_vae import HairstyleVAE
from prior.latent_maps import MapData, map_data_from_split, scalp_mask
from prior.model import GroomPrior
from prior.strand_vae import StrandVAE
from prior.synth import RECIPES
from prior.synth.dataset import SplitData, load_split, split_seeds, subset_split

BALD_THRESHOLD = 0.8  # baldness IoU threshold (paper Sec. 4.2)


def heldout_split(per_category: int = 10, data_dir: str | Path | None = None) -> SplitData:
    """The held-out test grooms: from a dataset folder, or regenerated from
    their seeds (deterministic, so the two are the same grooms)."""
    if data_dir is not None:
        return load_split(data_dir, "test")
    from prior.head import GUIDE_RES, template_head
    from prior.synth.dataset import groom_arrays, rebuild_strands

    scalp = template_head().scalp(GUIDE_RES)
    texels = np.argwhere(scalp.mask)
    roots = scalp.positions[scalp.mask]
    parts = []
    for c in RECIPES:
        for s in split_seeds("test", per_category):
            g = groom_arrays((c, s, 0))
            parts.append(
                (rebuild_strands(roots, g["displacements"]), g["present"], g["baldness"], c, s)
            )
    strands = np.stack([p[0] for p in parts])
    present = np.stack([p[1] for p in parts])
    strands[~present] = 0.0
    return SplitData(strands, present, np.stack([p[2] for p in parts]),
                     np.array([p[3] for p in parts]), np.array([p[4] for p in parts]), texels)  # fmt: skip


@torch.no_grad()
def strand_vae_metrics(prior: GroomPrior, strands: list[np.ndarray]) -> dict[str, float]:
    """Strand-VAE pos./loc. errors (mm) over grooms given as ``(N_i, 100, 3)`` arrays."""
    from prior.eval_metrics import strand_errors_mm

    pos, loc, groom = [], [], []
    for i, s in enumerate(strands):
        gt = torch.from_numpy(np.ascontiguousarray(s - s[:, :1], dtype=np.float32))
        for b in range(0, len(gt), 16384):
            chunk = gt[b : b + 16384]
            mu, _ = prior.strand_vae.encode_strands(chunk)
            p, q = strand_errors_mm(
                prior.strand_vae.decode_strands(mu, torch.zeros(len(chunk), 3)), chunk
            )
            pos.append(p.numpy())
            loc.append(q.numpy())
            groom.append(np.full(len(chunk), i))
    pos, loc, groom = np.concatenate(pos), np.concatenate(loc), np.concatenate(groom)
    return {
        "strand_vae_pos_err_mm": per_groom_mean(pos, groom),
        "strand_vae_loc_err_mm": per_groom_mean(loc, groom),
    }


@torch.no_grad()
def evaluate_hairstyle_vae(
    model: HairstyleVAE, strand_vae: StrandVAE, data: MapData
) -> dict[str, float]:
    """Guide errors (mm), baldness IoU at 0.8 and relative messiness on ``data`` (unmirrored grooms)."""
    from prior.eval_metrics import strand_errors_mm
    from prior.groom_stats import messiness

    model.eval()
    scalp = scalp_mask()
    d = data.split
    g = len(d.strands)
    mu, _ = model.encode(data.maps[:g], data.baldness[:g], scalp)
    m_hat, b_hat = model.decode(mu)
    lat = m_hat[:, :, d.texels[:, 0], d.texels[:, 1]].transpose(1, 2)  # (G, T, 64)
    roots = torch.from_numpy(d.strands[:, :, 0])
    pred = strand_vae.decode_strands(lat, roots)
    gt = torch.from_numpy(d.strands)
    pos, loc = strand_errors_mm(pred, gt)
    present = torch.from_numpy(d.present)
    per_groom = lambda v: float(((v * present).sum(1) / present.sum(1)).mean())  # noqa: E731
    bald_pred = torch.sigmoid(b_hat[:, 0]) > BALD_THRESHOLD
    bald_gt = torch.from_numpy(d.baldness > 0.5)
    on = scalp > 0
    inter = (bald_pred & bald_gt & on).flatten(1).sum(1).float()
    union = ((bald_pred | bald_gt) & on).flatten(1).sum(1).float()
    iou = torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
    mess_pred = np.mean([messiness(pred[i][present[i]].numpy()) for i in range(g)])
    mess_gt = np.mean([messiness(gt[i][present[i]].numpy()) for i in range(g)])
    return {
        "pos_err_mm": per_groom(pos),
        "loc_err_mm": per_groom(loc),
        "baldness_iou": float(iou.mean()),
        "messiness_rel_mm": float((mess_pred - mess_gt) * 1000),
    }


@torch.no_grad()
def prior_metrics(prior: GroomPrior, split: SplitData) -> dict[str, float]:
    """Strand-VAE and hairstyle-VAE metrics on a held-out split: on its recipe
    grooms, and (keys ``mixed_...``) on its ``mixed`` grooms where it has any."""
    mixed = split.category == "mixed"
    if mixed.all():
        return {f"mixed_{k}": v for k, v in _prior_metrics(prior, split).items()}
    out = _prior_metrics(prior, subset_split(split, ~mixed))
    if mixed.any():
        out |= {
            f"mixed_{k}": v for k, v in _prior_metrics(prior, subset_split(split, mixed)).items()
        }
    return out


def _prior_metrics(prior: GroomPrior, split: SplitData) -> dict[str, float]:
    out = strand_vae_metrics(
        prior, [split.strands[i][split.present[i]] for i in range(len(split.strands))]
    )
    hv = evaluate_hairstyle_vae(
        prior.hairstyle_vae, prior.strand_vae, map_data_from_split(split, prior.strand_vae)
    )
    out |= {f"hairstyle_vae_{k}" if k.endswith("err_mm") else k: v for k, v in hv.items()}
    out["grooms"] = int(len(split.strands))
    return out


@torch.no_grad()
def hairstyle_metrics(prior, split: SplitData, batch: int = 16) -> dict[str, float]:
    """Any :class:`prior.protocol.Prior` with a hairstyle code on a held-out split:
    every groom encoded (``encode_guides``) and decoded (``decode_hairstyle``);
    guide positional / local errors (mm, on the ground truth's present guides,
    per groom then over grooms), baldness IoU (bald = not ``present``) and
    relative messiness (mm, paper Table 5). The same numbers for every prior.
    A prior with a strand-level encoder (``encode_strands``: guides ``(B, T, 100,
    3)`` -> ``(B, T, D)``, an optional member) also gets
    ``strand_messiness_rel_mm``: the messiness after the strand level alone, so
    the smoothing of the two levels can be told apart."""
    from prior.eval_metrics import strand_errors_mm
    from prior.groom_stats import messiness

    if prior.hairstyle_size == 0:
        raise ValueError(f"the prior {prior.name!r} has no hairstyle code")
    pos, loc, iou, mess_p, mess_g, mess_s = [], [], [], [], [], []
    strand_level = hasattr(prior, "encode_strands")
    for s in range(0, len(split.strands), batch):
        gt = torch.from_numpy(split.strands[s : s + batch]).to(prior.roots.device)
        present = torch.from_numpy(split.present[s : s + batch]).to(gt.device)
        g = prior.decode_hairstyle(prior.encode_guides(gt, present))
        p, q = strand_errors_mm(g.strands.float(), gt)
        if strand_level:
            only = prior.decode_strands(prior.encode_strands(gt))
        for i in range(len(gt)):
            m = present[i]
            pos.append(float(p[i][m].mean()))
            loc.append(float(q[i][m].mean()))
            bald_p, bald_g = ~g.present[i], ~m
            union = int((bald_p | bald_g).sum())
            iou.append(1.0 if union == 0 else int((bald_p & bald_g).sum()) / union)
            mess_p.append(messiness(g.strands[i][m].cpu().numpy()))
            mess_g.append(messiness(gt[i][m].cpu().numpy()))
            if strand_level:
                mess_s.append(messiness(only[i][m].cpu().numpy()))
    out = {
        "hairstyle_pos_err_mm": float(np.mean(pos)),
        "hairstyle_loc_err_mm": float(np.mean(loc)),
        "baldness_iou": float(np.mean(iou)),
        "messiness_rel_mm": float((np.mean(mess_p) - np.mean(mess_g)) * 1000),
        "grooms": int(len(split.strands)),
    }
    if strand_level:
        out["strand_messiness_rel_mm"] = float((np.mean(mess_s) - np.mean(mess_g)) * 1000)
    return out


@torch.no_grad()
def upsampler_penetration(model=None, per_category: int = 2,
                          categories: list[str] | None = None) -> dict:  # fmt: skip
    """Per mille of strands (and vertices) inside the head after upsampling the
    held-out recipe guide grooms with nearest, bilinear and (with ``model``)
    the neural upsampler (a :class:`prior.upsampler.Upsampler`); no penetration
    correction (paper Table 4). The test seeds after the ones the upsampler's
    training validated on (``prior.upsampler.VALIDATION_SEEDS``). Returns
    per-groom ``rows``, their ``mean`` and ``grooms``; keys
    ``<method>_strand`` / ``<method>_vertex``."""
    from prior.densify import upsample
    from prior.head import template_head
    from prior.refine import penetration_permille
    from prior.synth import generate
    from prior.upsampler import VALIDATION_SEEDS

    head = template_head()
    rows = []
    for c in categories or list(RECIPES):
        for s in split_seeds("test", VALIDATION_SEEDS + per_category)[VALIDATION_SEEDS:]:
            g = generate(c, s, roots="guide", head=head)
            row = {"category": c, "seed": s}
            for m in ("nearest", "bilinear") + (("neural",) if model is not None else ()):
                dense = upsample(g.strands, texels=g.texels, method=m, head=head, upsampler=model)
                row[f"{m}_strand"] = penetration_permille(dense, head, per="strand")
                row[f"{m}_vertex"] = penetration_permille(dense, head)
            rows.append(row)
    mean = {
        k: float(np.mean([r[k] for r in rows]))
        for k in rows[0]
        if k.endswith(("_strand", "_vertex"))
    }
    return {"rows": rows, "mean": mean, "grooms": len(rows)}
