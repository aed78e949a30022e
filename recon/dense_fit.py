"""Dense refinement (reconstruction stage 5): a smooth displacement of the
densified groom, fitted to the photos.

Stage 3 fits ~320 guides, 1-3 cm apart on the scalp; the densification then
fills the gaps with interpolated strands that no image has seen. The dense
fit corrects them with a displacement field over the scalp map and along the
strand, so that neighbouring strands move together (wisps, noise and the
strands' shapes survive) while the field is fine enough (default 48 x 64
texels, twice the guide map) to move a gap-filling strand on its own:

* ``field (K, 3, H, W)``: ``K`` knots along the strand (knot ``k`` at
  point index ``k * (L - 1) / K``, ``k = 1..K``; the root is knot 0 and
  never moves), ``3`` template-frame axes, metres, on a scalp UV grid.
* :func:`displace`: each strand reads the field bilinearly at its root UV
  and linearly between knots along its points. Linear in the field.
* :func:`field_smoothness`: the mean squared difference between
  neighbouring texels and neighbouring knots (the root's zero included).

:func:`fit_dense` samples a few thousand dense strands per step,
scores them with the same image and penetration terms as stage 3, and adds
a trust region on the displacement (:func:`recon.objective.drift`) and the
smoothness; at the end the field moves every strand and Appendix C's
penetration correction runs again.
"""

from __future__ import annotations

import torch

__all__ = [
    "bilinear_at",
    "displace",
    "field_smoothness",
    "fit_dense",
    "root_uv_of",
    "zero_field",
]


def zero_field(knots: int, resolution: tuple[int, int], dtype=torch.float32, device=None):
    """A ``(knots, 3, H, W)`` field of zeros (no displacement)."""
    if knots < 1 or min(resolution) < 2:
        raise ValueError(f"need >= 1 knot and a >= 2 x 2 grid, got {knots}, {resolution}")
    return torch.zeros(knots, 3, *resolution, dtype=dtype, device=device)


def _check(points: torch.Tensor, root_uv: torch.Tensor, field: torch.Tensor) -> None:
    if points.ndim != 3 or points.shape[-1] != 3 or points.shape[1] < 2:
        raise ValueError(f"points must be (N, L >= 2, 3), got {tuple(points.shape)}")
    if root_uv.shape != (points.shape[0], 2):
        raise ValueError(f"root_uv must be ({points.shape[0]}, 2), got {tuple(root_uv.shape)}")
    if field.ndim != 4 or field.shape[1] != 3:
        raise ValueError(f"field must be (K, 3, H, W), got {tuple(field.shape)}")


def knot_weights(length: int, knots: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """``(L, K)``: the linear (hat-function) weight of knot ``k = 1..K`` at each
    of ``L`` points; point 0 (the root) has all-zero weights, the tip is knot K."""
    t = torch.linspace(0.0, float(knots), length, dtype=dtype, device=device)
    k = torch.arange(1, knots + 1, dtype=dtype, device=device)
    return (1.0 - (t[:, None] - k[None]).abs()).clamp(min=0.0)


def displace(points: torch.Tensor, root_uv: torch.Tensor, field: torch.Tensor) -> torch.Tensor:
    """Move strands by the field.

    Args:
        points: ``(N, L, 3)`` strands, metres, point 0 the root.
        root_uv: ``(N, 2)`` scalp UV of each root in [0, 1] (column, row
            fraction, :class:`prior.strands.Strands` convention).
        field: ``(K, 3, H, W)`` knot displacements, metres; texel ``(0, 0)``
            sits at UV ``(0, 0)``, texel ``(H-1, W-1)`` at ``(1, 1)``.

    Returns:
        ``(N, L, 3)`` displaced strands (roots unchanged), differentiable in
        ``field`` (and ``points``).
    """
    _check(points, root_uv, field)
    k = field.shape[0]
    knots = bilinear_at(field.reshape(k * 3, *field.shape[2:]), root_uv)  # (N, K * 3)
    knots = knots.reshape(-1, k, 3)
    wts = knot_weights(points.shape[1], k, field.dtype, field.device)
    return points + torch.einsum("lk,nkc->nlc", wts, knots).to(points.dtype)


def bilinear_at(grid: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``grid (C, H, W)`` read bilinearly at ``uv (N, 2)`` -> ``(N, C)``.

    ``uv`` is (column, row) fraction in [0, 1], clamped; the grid's corner
    texels sit at UV 0 and 1 (``grid_sample``'s ``align_corners=True``;
    note the scalp maps of :mod:`prior.head` put texel centres at
    ``(i + 0.5) / W`` instead). Written with gathers rather than
    ``grid_sample`` because the field is the fitted parameter and
    ``grid_sample``'s backward has no deterministic CUDA version, while a
    gather's backward (an accumulating index_put) does."""
    c, h, w = grid.shape
    uv = uv.to(grid.dtype).clamp(0.0, 1.0)
    x, y = uv[:, 0] * (w - 1), uv[:, 1] * (h - 1)
    x0 = x.floor().clamp(max=w - 2).long()
    y0 = y.floor().clamp(max=h - 2).long()
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    flat = grid.reshape(c, h * w).t()  # (H * W, C)
    i00 = y0 * w + x0
    top = flat[i00] * (1 - fx) + flat[i00 + 1] * fx
    bottom = flat[i00 + w] * (1 - fx) + flat[i00 + w + 1] * fx
    return top * (1 - fy) + bottom * fy


def field_smoothness(field: torch.Tensor) -> torch.Tensor:
    """Mean squared difference (field units²) between neighbouring texels
    (rows and columns) plus that between successive knots, the root's zero
    displacement counted as knot 0."""
    if field.ndim != 4 or field.shape[1] != 3:
        raise ValueError(f"field must be (K, 3, H, W), got {tuple(field.shape)}")
    rows = (field[:, :, 1:] - field[:, :, :-1]).square().sum(1).mean()
    cols = (field[:, :, :, 1:] - field[:, :, :, :-1]).square().sum(1).mean()
    chain = torch.cat([torch.zeros_like(field[:1]), field])
    along = (chain[1:] - chain[:-1]).square().sum(1).mean()
    return rows + cols + along


def root_uv_of(points: torch.Tensor, head=None) -> torch.Tensor:
    """``(N, 2)`` scalp UV of the nearest dense scalp texel to each root of
    ``points (N, L, 3)`` (template frame): for a groom that lost its UVs."""
    import numpy as np
    from scipy.spatial import cKDTree

    from prior.head import DENSE_RES, template_head

    scalp = (head or template_head()).scalp(DENSE_RES)
    roots = points[:, 0].detach().cpu().double().numpy()
    _, idx = cKDTree(scalp.positions[scalp.mask]).query(roots)
    return torch.from_numpy(np.asarray(scalp.uv[scalp.mask][idx], dtype=np.float32))


def fit_dense(points: torch.Tensor, root_uv: torch.Tensor, objective, cfg, head, run):
    """Stage 5: fit the displacement field to the images and move the groom.

    Each step scores ``cfg.dense.dense_strands`` dense strands (drawn anew per step,
    seeded by the step so a resumed run draws the same ones) with the stage-3
    image and penetration terms plus the trust region and the field's
    smoothness. Then every strand moves and Appendix C's penetration
    correction runs again (when the refinement config has it on).

    Args:
        points: ``(N, 100, 3)`` the densified groom, template frame, metres.
        root_uv: ``(N, 2)`` its roots' scalp UV.
        objective: the stage-3 :class:`recon.objective.Objective`.
        cfg: the run's :class:`recon.config.FitConfig`.
        head: the template head.
        run: the :class:`recon.optimise.RunState` (checkpoint ``dense_fit``).

    Returns:
        ``(M, 100, 3)`` numpy, the moved groom (M <= N: strands that still
        penetrate are removed), and a summary for metrics.json.
    """
    from prior.refine import correct_penetration
    from recon.objective import drift
    from recon.optimise import optimise

    d, seed = cfg.dense, cfg.run.seed
    grid = tuple(d.dense_resolution)
    device = objective.scale.device
    n = len(points)
    m = min(d.dense_strands, n)
    every = torch.ones(m, dtype=torch.bool, device=device)

    def sample(step: int) -> torch.Tensor:
        g = torch.Generator().manual_seed((seed * 1_000_003 + step) % 2**64)
        return torch.randperm(n, generator=g)[:m].sort().values

    def dense_loss(field, step):
        idx = sample(step)
        base, uv = points[idx].to(device), root_uv[idx].to(device)
        moved = displace(base, uv, field * 0.01)  # the field is in cm
        total, terms = objective(moved, every, interpolate=False)
        reg = cfg.objective.anchor_weight * drift(moved, base)
        return total + reg + d.dense_smooth_weight * field_smoothness(field), terms

    with torch.no_grad():
        before = float(dense_loss(zero_field(d.dense_knots, grid, device=device), -1)[0])
    field = optimise("dense_fit", zero_field(d.dense_knots, grid, device=device), dense_loss,
                     d.dense_steps, d.lr_dense, run, decay=True)  # fmt: skip
    with torch.no_grad():
        after = float(dense_loss(field, -1)[0])
        cpu_field = field.cpu() * 0.01
        moved, shift = torch.empty_like(points), torch.empty(points.shape[:2])
        for i in range(0, n, 20000):  # in chunks: the groom is ~180 MB
            moved[i : i + 20000] = displace(
                points[i : i + 20000], root_uv[i : i + 20000], cpu_field
            )
            shift[i : i + 20000] = (moved[i : i + 20000] - points[i : i + 20000]).norm(dim=-1)
    summary = {
        "steps": d.dense_steps,
        "strands_per_step": m,
        # on one more random draw (step -1), the same before and after; all terms
        "loss_before": round(before, 5),
        "loss_after": round(after, 5),
        "mean_displacement_mm": round(float(shift.mean()) * 1000, 3),
        "max_displacement_mm": round(float(shift.max()) * 1000, 3),
        "removed_penetrating": 0,
        "bent": 0,
    }
    if cfg.densify.refine.penetration:
        moved, keep, pen = correct_penetration(moved, head)
        moved = moved[keep]
        summary["removed_penetrating"], summary["bent"] = pen["removed"], pen["bent"]
    run.log(f"[dense_fit] loss {before:.4f} -> {after:.4f}, "
            f"mean shift {summary['mean_displacement_mm']:.2f} mm")  # fmt: skip
    return moved.numpy(), summary
