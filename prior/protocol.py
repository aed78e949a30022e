"""The ``Prior`` protocol: everything the reconstruction asks of a hair prior.

The reconstruction (:mod:`recon.fit`) talks to a prior through these
members and nothing else, so priors can be swapped (``groomfit reconstruct
--prior NAME``, :mod:`prior.registry`) and compared (``groomfit bench
--priors all``). A prior describes guide strands on the ``T`` scalp texels of
the template head's 24 x 32 map (:mod:`prior.head`) by

* an optional **hairstyle code** ``u (B, H)`` in standard units (a Gaussian
  prior is ``‖u‖²``; ``H = 0``: no hairstyle code, stage 2 is skipped),
* **per-guide codes** ``z (B, T, D)``, decoded independently per guide,
* a **baldness** pattern ``present (B, T)``.

Built in: ``groomgen`` (:class:`prior.model.GroomPrior`, strand-VAE +
hairstyle-VAE on the frequency code), ``spatial-vae`` (the same networks on
root-relative points, the paper's ablation), ``freq-pca``
(:class:`prior.freq_pca.FreqPCAPrior`) and ``none``
(:class:`prior.points_prior.PointsPrior`). A third-party prior is any object
with these members, registered under the ``groomfit.priors`` entry point
(see ``examples/bezier_prior``).

Shapes: strands ``(B, T, 100, 3)`` metres in the template head frame; roots
``(T, 3)``; ``texels (T, 2)`` long (row, col).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch

__all__ = [
    "Guides",
    "GuidePrior",
    "MEMBERS",
    "Prior",
    "baldness_map",
    "check_prior",
    "densify_guides",
    "latent_map",
]


@dataclass
class Guides:
    """Decoded guides: ``strands (B, T, 100, 3)`` metres, ``present (B, T)`` bool
    (False where bald), ``baldness (B, 24, 32)`` probabilities, ``latents
    (B, T, D)`` the per-guide codes that decode to ``strands``."""

    strands: torch.Tensor
    present: torch.Tensor
    baldness: torch.Tensor
    latents: torch.Tensor

    def groom(self, i: int = 0):
        """Groom ``i`` as :class:`prior.strands.Strands` (present guides, with root UVs)."""
        import numpy as np

        from prior.head import GUIDE_RES, template_head
        from prior.strands import Strands

        scalp = template_head().scalp(GUIDE_RES)
        uv = torch.from_numpy(np.asarray(scalp.uv[scalp.mask]))
        keep = self.present[i]
        return Strands(self.strands[i][keep].float(), uv[keep.cpu()].to(self.strands.device))

    def out_of_head(self, head=None) -> tuple[Guides, dict]:
        """The guides with their strands bent out of the head by the penetration
        correction of the densification (paper App. C, :func:`prior.refine.
        correct_penetration`), for grooms that are written out rather than fitted
        (the decoders know the head only from their training data). No guide is
        removed: a bald patch is worse than a guide still grazing the scalp.
        Not differentiable. Returns the new guides and the correction's report
        (summed over the batch; ``still_inside``: strands left with a vertex inside)."""
        from prior.refine import correct_penetration

        strands, report = self.strands.detach().clone(), {}
        for b in range(len(strands)):
            on = self.present[b]
            strands[b][on], keep, rep = correct_penetration(strands[b][on], head)
            rep["still_inside"] = int((~keep).sum())
            for k, v in rep.items():
                if k != "removed":
                    report[k] = report.get(k, 0) + int(v)
        return Guides(strands, self.present, self.baldness, self.latents), report


@runtime_checkable
class Prior(Protocol):
    """A hair prior the reconstruction can fit (module docstring)."""

    name: str  # the registry name, e.g. "groomgen"
    head: object  # the prior.head.TemplateHead its guides live on
    roots: torch.Tensor  # (T, 3) guide roots, metres
    texels: torch.Tensor  # (T, 2) long: (row, col) of each guide in the 24 x 32 map
    hairstyle_size: int  # H of the hairstyle code; 0 = none (stage 2 skipped)
    strand_size: int  # D of a per-guide code
    strand_lr: float  # Adam step of the per-guide codes (their units)
    strand_steps_scale: float  # stage-3 steps = round(FitConfig.strand_steps * this)

    def to(self, device) -> Prior:
        """Move every tensor to ``device``; returns self."""
        ...

    def fingerprint(self) -> str:
        """A short string that changes whenever the prior's weights change (cache keys)."""
        ...

    def hairstyle_candidates(self, seed: int, count: int) -> torch.Tensor:
        """``(count, H)`` hairstyle codes drawn from the prior with ``seed``."""
        ...

    def encode_guides(self, strands: torch.Tensor, present: torch.Tensor,
                      refine: int = 0) -> torch.Tensor:  # fmt: skip
        """Guides ``(B, T, 100, 3)`` with ``present (B, T)`` -> hairstyle codes ``(B, H)``;
        ``refine``: steps that move an approximate (amortised) encoder's code
        towards the guides (a prior whose encoder is exact ignores it)."""
        ...

    def decode_hairstyle(self, u: torch.Tensor) -> Guides:
        """Hairstyle codes ``(B, H)`` -> :class:`Guides` (differentiable in ``u``)."""
        ...

    def hairstyle_regulariser(self, u: torch.Tensor) -> torch.Tensor:
        """Weighted prior term of a hairstyle code ``u (1, H)``: a scalar."""
        ...

    def initial_strands(self) -> torch.Tensor:
        """``(T, D)`` per-guide codes to start from when ``H == 0``."""
        ...

    def decode_strands(self, z: torch.Tensor) -> torch.Tensor:
        """Per-guide codes ``(B, T, D)`` -> strands ``(B, T, 100, 3)`` (differentiable)."""
        ...

    def strand_regulariser(self, z: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        """Weighted prior term of per-guide codes ``z (T, D)`` (``present (T,)``): a scalar."""
        ...

    def densify(self, guides: torch.Tensor, present: torch.Tensor, **options):
        """Guides ``(T, 100, 3)``, ``present (T,)`` -> ``(Strands, report)``: the dense
        groom. ``options``: :func:`densify_guides`'s (method, frame, detail_sigma, refine,
        progress)."""
        ...

    def codes(
        self, u: torch.Tensor | None, z: torch.Tensor | None, present: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The fitted parameters as :func:`prior.model.save_codes` tensors: ``h (1, H)``
        (when there is a hairstyle code), ``latent_map (1, D, 24, 32)``, ``baldness (1, 1, 24, 32)``."""
        ...

    def decode_codes(self, codes: dict[str, torch.Tensor]) -> Guides:
        """The guides of a codes dict written by :meth:`codes` (``groomfit densify CODES``)."""
        ...


MEMBERS = (
    "name", "head", "roots", "texels", "hairstyle_size", "strand_size", "strand_lr",
    "strand_steps_scale", "to", "fingerprint", "hairstyle_candidates", "encode_guides",
    "decode_hairstyle", "hairstyle_regulariser", "initial_strands", "decode_strands",
    "strand_regulariser", "densify", "codes", "decode_codes",
)  # fmt: skip
"""Every member of :class:`Prior` (a test keeps it equal to the protocol)."""


def check_prior(prior: object, where: str = "prior") -> Prior:
    """``prior`` if it has every member of :class:`Prior`, else a :class:`GroomfitError`
    naming the missing ones (a third-party prior's author sees what to add)."""
    from prior import GroomfitError

    missing = [n for n in MEMBERS if not hasattr(prior, n)]
    if missing:
        raise GroomfitError(f"{where} is not a groomfit Prior: it lacks {', '.join(missing)}")
    if not isinstance(prior.hairstyle_size, int) or prior.hairstyle_size < 0:
        raise GroomfitError(f"{where}: hairstyle_size must be an int >= 0")
    if not isinstance(prior.strand_size, int) or prior.strand_size < 1:
        raise GroomfitError(f"{where}: strand_size must be an int >= 1")
    for attr in ("strand_lr", "strand_steps_scale"):
        v = getattr(prior, attr)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise GroomfitError(f"{where}: {attr} must be a number > 0, not {v!r}")
    return prior  # type: ignore[return-value]


def latent_map(z: torch.Tensor, texels: torch.Tensor) -> torch.Tensor:
    """Per-guide codes ``(B, T, D)`` -> map ``(B, D, 24, 32)`` (zeros off the scalp)."""
    from prior.head import GUIDE_RES

    out = torch.zeros(z.shape[0], z.shape[2], *GUIDE_RES, device=z.device, dtype=z.dtype)
    out[:, :, texels[:, 0], texels[:, 1]] = z.transpose(1, 2)
    return out


def baldness_map(present: torch.Tensor, texels: torch.Tensor) -> torch.Tensor:
    """``present (T,)`` -> ``(1, 1, 24, 32)`` float, 1 = bald (off-scalp texels are bald)."""
    from prior.head import GUIDE_RES

    out = torch.ones(1, 1, *GUIDE_RES)
    t = texels.cpu()
    out[0, 0, t[:, 0], t[:, 1]] = (~present.cpu()).float()
    return out


def densify_guides(
    guides: torch.Tensor,
    present: torch.Tensor,
    *,
    method: str | None = None,
    frame: str = "scalp",
    detail_sigma: float | None = None,
    refine=None,
    progress=None,
):
    """Guides ``(T, 100, 3)`` on the scalp texels -> the dense groom (~150K strands):
    :func:`prior.densify.upsample` (keeping each strand's detail, ``detail_sigma``
    metres, default :data:`prior.densify.DETAIL_SIGMA`; 0 blends whole strands)
    then :func:`prior.refine.refine`. Returns ``(Strands, report)``. Priors share
    it: densification works on guide strands."""
    from prior.densify import DEFAULT_METHOD, DETAIL_SIGMA, upsample
    from prior.refine import RefineConfig
    from prior.refine import refine as run_refine

    sigma = DETAIL_SIGMA if detail_sigma is None else detail_sigma
    dense = upsample(guides.cpu(), present.cpu(), method=method or DEFAULT_METHOD, frame=frame,
                     detail_sigma=sigma)  # fmt: skip
    return run_refine(dense, refine or RefineConfig(), progress=progress)


class GuidePrior:
    """Shared members for priors on the template head's guide texels: subclass
    it and set ``name``, ``head``, ``texels``, ``roots`` and the sizes, then write
    the decoders and regularisers. Gives :meth:`densify` (the standard
    densification), :meth:`codes` / :meth:`decode_codes` (per-guide codes as a
    latent-map) and, for priors without a hairstyle code, hairstyle members
    that refuse with a clear error."""

    hairstyle_size = 0

    def _no_hairstyle(self, *args, **kwargs):
        from prior import GroomfitError

        raise GroomfitError(f"the {self.name!r} prior has no hairstyle code (use --mode full)")

    hairstyle_candidates = encode_guides = decode_hairstyle = hairstyle_regulariser = _no_hairstyle

    def code_for_file(self, u: torch.Tensor) -> torch.Tensor:
        """The hairstyle code as the codes file stores it (default: ``u`` itself)."""
        return u

    def code_from_file(self, h: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`code_for_file`."""
        return h

    def densify(self, guides: torch.Tensor, present: torch.Tensor, **options):
        return densify_guides(guides, present, **options)

    def codes(self, u, z, present) -> dict[str, torch.Tensor]:
        out = {"baldness": baldness_map(present, self.texels)}
        if z is not None:
            out["latent_map"] = latent_map(z[None].detach().cpu(), self.texels.cpu())
        if u is not None:
            out["h"] = self.code_for_file(u).detach().cpu()
        return out

    def decode_codes(self, codes: dict[str, torch.Tensor]) -> Guides:
        """The latent-map (with its baldness) when present, else the hairstyle code."""
        from prior import GroomfitError
        from prior.head import GUIDE_RES

        t = self.texels
        if "latent_map" in codes and bool(codes["latent_map"].abs().sum() > 0):
            m = codes["latent_map"].float().to(t.device)
            if m.shape[1] != self.strand_size:
                raise GroomfitError(
                    f"the codes' latent-map has {m.shape[1]} channels; the {self.name!r} "
                    f"prior's codes have {self.strand_size}"
                )
            z = m[:, :, t[:, 0], t[:, 1]].transpose(1, 2)
            bald = codes.get("baldness", torch.zeros(1, 1, *GUIDE_RES)).float().to(t.device)[:, 0]
            present = bald[:, t[:, 0], t[:, 1]] <= 0.5
            return Guides(self.decode_strands(z), present, bald, z)
        if "h" not in codes or self.hairstyle_size == 0:
            raise GroomfitError(f"the codes hold no latent-map the {self.name!r} prior can decode")
        return self.decode_hairstyle(self.code_from_file(codes["h"].float().to(t.device)))
