"""The reconstruction's loss terms: pure functions of tensors, each differentiable
in the strand geometry (``gradcheck``-ed in float64 in the tests).

Image terms (per view; pixels, the SPEC §2 conventions):

* :func:`orientation_loss` -- ``w · sin²(φ − θ)`` between the projected segment
  angle φ and the measured undirected angle θ, confidence-weighted, computed
  from the doubled-angle field ``[w, w cos 2θ, w sin 2θ]`` as
  ``(w − cos 2φ · w cos 2θ − sin 2φ · w sin 2θ) / 2``: no atan2, no wrap-around.
* :func:`outside_loss` -- hair points the head does not hide must fall inside
  the hair mask: a robust penalty on the distance to the mask.
* :func:`coverage_loss` -- the other direction: every (sampled) mask pixel
  should have a projected hair point nearby (a one-sided 2D Chamfer term).

Scene terms: :func:`penetration_loss` (head SDF), and the combination over
views :func:`robust_view_mean`, which down-weights the few
views whose loss is far above the others (a wrong mask, a bumped camera).
"""

from __future__ import annotations

import torch

__all__ = [
    "orientation_loss",
    "orientation_error",
    "local_orientation",
    "local_orientation_loss",
    "outside_loss",
    "coverage_loss",
    "penetration_loss",
    "huber",
    "robust_view_mean",
    "robust_weights",
]


def huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    """Huber penalty of ``x >= 0`` scaled to equal ``x`` for large ``x``:
    ``x² / (2 delta)`` below ``delta``, ``x - delta / 2`` above."""
    return torch.where(x < delta, 0.5 * x * x / delta, x - 0.5 * delta)


def orientation_loss(
    directions: torch.Tensor, field: torch.Tensor, eps: float = 0.01
) -> tuple[torch.Tensor, torch.Tensor]:
    """Confidence-weighted ``sin²`` between segment and measured orientations.

    Args:
        directions: ``(N, 2)`` projected segment vectors (pixels; any length).
        field: ``(N, 3)`` the doubled-angle field sampled at the segments,
            ``[w, w cos 2θ, w sin 2θ]``.
        eps: squared pixel length below which a segment's angle fades out
            (a segment seen end-on has no angle).

    Returns:
        ``(sum of w · sin²(φ − θ), sum of w)``: divide for the mean; kept apart
        so views and batches can be pooled.
    """
    if directions.ndim != 2 or directions.shape[1] != 2 or field.shape != (len(directions), 3):
        raise ValueError(
            f"directions must be (N, 2) and field (N, 3), got {tuple(directions.shape)}, "
            f"{tuple(field.shape)}"
        )
    return orientation_error(directions, field, eps).sum(), field[:, 0].sum()


def orientation_error(
    directions: torch.Tensor, field: torch.Tensor, eps: float = 0.01
) -> torch.Tensor:
    """``(...)`` each segment's ``w · sin²(φ − θ)`` for ``directions (..., 2)``
    and the field ``(..., 3)`` at them: :func:`orientation_loss` before its
    sum."""
    dx, dy = directions[..., 0], directions[..., 1]
    n2 = dx * dx + dy * dy + eps
    cos2, sin2 = (dx * dx - dy * dy) / n2, 2 * dx * dy / n2
    return 0.5 * (field[..., 0] - cos2 * field[..., 1] - sin2 * field[..., 2])


def local_orientation(
    directions: torch.Tensor,
    centres: torch.Tensor,
    targets: torch.Tensor,
    size: tuple[int, int],
    sigma: float,
    eps: float = 0.01,
) -> torch.Tensor:
    """The strands' dominant orientation around each target pixel.

    Each segment's doubled-angle vector ``(cos 2φ, sin 2φ)`` (faded out for
    segments seen end-on, as in :func:`orientation_loss`) is splatted
    bilinearly at its centre and smoothed with a Gaussian of ``sigma``
    pixels; the sum is read bilinearly at ``targets``. Its direction is the
    dominant orientation of the segments near a target, its length (1 for
    one segment right on it) how much of it they agree on. Differentiable in
    ``directions`` and ``centres``.

    Args:
        directions: ``(N, 2)`` projected segment vectors (pixels).
        centres: ``(N, 2)`` their midpoints ``(u, v)`` (pixels).
        targets: ``(M, 2)`` pixels to read at.
        size: ``(H, W)`` of the image.
        sigma: the smoothing (pixels, > 0).

    Returns:
        ``(M, 2)`` Gaussian-weighted sums of doubled-angle vectors, in units of
        one segment at the kernel's peak.
    """
    from kornia.filters import gaussian_blur2d

    from recon.project import sample_maps

    if directions.ndim != 2 or directions.shape[1] != 2 or centres.shape != directions.shape:
        raise ValueError(
            f"directions and centres must be (N, 2), got {tuple(directions.shape)}, "
            f"{tuple(centres.shape)}"
        )
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    h, w = size
    # a grid of cells of about sigma / 2 pixels: the kernel spans a few cells
    cell = max(1.0, sigma / 2.0)
    gh, gw = int(h / cell) + 2, int(w / cell) + 2
    dx, dy = directions[:, 0], directions[:, 1]
    n2 = dx * dx + dy * dy + eps
    vec = torch.stack([(dx * dx - dy * dy) / n2, 2 * dx * dy / n2], 1)
    q = centres / cell
    q0 = q.floor().detach()
    f = q - q0
    grid = torch.zeros(2, gh * gw, dtype=vec.dtype, device=vec.device)
    for ox, oy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        wx = f[:, 0] if ox else 1 - f[:, 0]
        wy = f[:, 1] if oy else 1 - f[:, 1]
        iu, iv = q0[:, 0].long() + ox, q0[:, 1].long() + oy
        ok = (iu >= 0) & (iu < gw) & (iv >= 0) & (iv < gh)
        grid = grid.index_add(1, (iu + gw * iv)[ok], (vec * (wx * wy)[:, None])[ok].T)
    s = sigma / cell
    # splatting and reading bilinearly each add a triangle kernel's variance, 1/6 cell²
    blur = max(s * s - 1.0 / 3.0, 0.05) ** 0.5
    k = 2 * int(3 * blur) + 1
    maps = gaussian_blur2d(grid.reshape(1, 2, gh, gw), (k, k), (blur, blur), border_type="constant")
    return sample_maps(maps[0] * (2 * torch.pi * s * s), targets / cell)


def local_orientation_loss(
    local: torch.Tensor, field: torch.Tensor, floor: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Confidence-weighted ``sin²`` between the strands' dominant orientation
    around each pixel (:func:`local_orientation`) and the measured one.

    The measured orientation is the dominant one of the hair around a pixel
    (the filter's footprint), of many strands; the strands the fit draws are
    a sample of the groom, so theirs is too: one drawn strand that crosses its
    neighbours is not an error, their mean direction is what the photo shows.

    Args:
        local: ``(M, 2)`` doubled-angle sums at the pixels.
        field: ``(M, 3)`` the measured field there, ``[w, w cos 2θ, w sin 2θ]``.
        floor: sums shorter than this are shrunk towards 0 (a pixel with no
            segment near gives ``w / 2``, the loss of a random orientation).

    Returns:
        ``(sum, sum of w)``, as :func:`orientation_loss`.
    """
    if local.ndim != 2 or local.shape[1] != 2 or field.shape != (len(local), 3):
        raise ValueError(
            f"local must be (M, 2) and field (M, 3), got {tuple(local.shape)}, {tuple(field.shape)}"
        )
    unit = local / (local.square().sum(1, keepdim=True) + floor * floor).sqrt()
    loss = 0.5 * (field[:, 0] - unit[:, 0] * field[:, 1] - unit[:, 1] * field[:, 2])
    return loss.sum(), field[:, 0].sum()


def outside_loss(distance: torch.Tensor, delta: float = 2.0) -> torch.Tensor:
    """Mean Huber penalty of ``distance (N,)`` (pixels from each point to the
    mask, 0 inside); 0 for no points."""
    if distance.ndim != 1:
        raise ValueError(f"distance must be (N,), got {tuple(distance.shape)}")
    if len(distance) == 0:
        return distance.sum()
    return huber(distance, delta).mean()


def coverage_loss(
    points: torch.Tensor,
    targets: torch.Tensor,
    delta: float = 4.0,
    nearest: torch.Tensor | None = None,
    chunk: int = 4096,
) -> torch.Tensor:
    """Mean over ``targets (M, 2)`` of the Huber distance to the nearest of
    ``points (N, 2)`` (pixels).

    The nearest point is found without gradients (by brute force, or given as
    ``nearest (M,)`` indices, e.g. from :func:`recon.project.nearest_points`);
    the distance to it is then recomputed differentiably, so the gradient
    pulls that point towards the uncovered pixel. With no points the loss is a
    large constant (no gradient).
    """
    if points.ndim != 2 or points.shape[1] != 2 or targets.ndim != 2 or targets.shape[1] != 2:
        raise ValueError(
            f"points and targets must be (N, 2) and (M, 2), got {tuple(points.shape)}, "
            f"{tuple(targets.shape)}"
        )
    if len(targets) == 0:
        return points.sum() * 0.0
    if len(points) == 0:
        return torch.full((), 1e3, dtype=targets.dtype, device=targets.device)
    if nearest is None:
        with torch.no_grad():
            nearest = torch.cat(
                [
                    torch.cdist(targets[i : i + chunk], points.detach()).argmin(1)
                    for i in range(0, len(targets), chunk)
                ]
            )
    d = (points[nearest] - targets).square().sum(1).add(1e-12).sqrt()
    return huber(d, delta).mean()


def penetration_loss(sdf: torch.Tensor, margin: float = 0.002) -> torch.Tensor:
    """Mean of ``relu(margin - sdf)²`` over the head SDF values ``sdf (N,)``
    (metres) of hair points: zero for hair at least ``margin`` outside the head.
    Returned in mm² so its scale matches the image terms."""
    return (torch.relu(margin - sdf) * 1e3).square().mean()


def robust_weights(badness: torch.Tensor, c: float = 3.0) -> torch.Tensor:
    """Weights ``1 / (1 + (b / (c · median b))²)`` of non-negative per-view
    ``badness (V,)`` (no gradient): 1 for a typical view, small for one far
    worse than the median."""
    if badness.ndim != 1 or len(badness) == 0:
        raise ValueError("badness must be a non-empty (V,) tensor")
    with torch.no_grad():
        med = badness.median().clamp_min(1e-12)
        return 1.0 / (1.0 + (badness / (c * med)).square())


def robust_view_mean(
    losses: torch.Tensor, c: float = 3.0, trust: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Combine per-view losses ``(V,)`` with weights ``w = robust_weights(losses)``
    (held constant for the gradient): views far worse than the median -- a
    wrong mask, a perturbed camera -- count less instead of dragging the groom.

    But a view can also be far worse because the groom is still wrong there,
    and then it is the view to listen to. ``trust (V,)`` in [0, 1] says how far
    each view's mask agrees with the others (:func:`recon.stages.objective`:
    :func:`robust_weights` of ``1 -`` :func:`recon.geometry.volume.mask_agreement`);
    the loss may discount a view only as far as the others contradict it:
    ``w ** (1 - trust)``, 1 for a fully trusted view however high its loss,
    the loss's weight for a view the others reject.
    Returns ``(weighted mean, weights (V,))``."""
    if losses.ndim != 1 or len(losses) == 0:
        raise ValueError("losses must be a non-empty (V,) tensor")
    w = robust_weights(losses.detach(), c)
    if trust is not None:
        t = torch.as_tensor(trust, dtype=losses.dtype, device=losses.device)
        if t.shape != losses.shape or not bool(((t >= 0) & (t <= 1)).all()):
            raise ValueError(f"trust must be ({len(losses)},) in [0, 1]")
        w = w ** (1.0 - t)
    return (w * losses).sum() / w.sum(), w
