"""Neural upsampler (paper Sec. 3.4, Table 8): guides -> a 5-channel weight map.

Per dense (216 x 288) scalp texel the input feature is the low-frequency
code of its four neighbouring guides (:class:`prior.guide_grid.Neighbours`
corner order), the code of their bilinear blend, the four UV distances to
them and four presence flags (the neighbour exists and is not bald); the
output is the weight map ``W (5, H, W)`` that :func:`prior.densify.combine`
turns into strands, ``Y = sum_i W_i X_i + W_5 B(X)``.

    up = Upsampler.load()                                 # prior/weights/upsampler.safetensors
    w = up.weight_map(guides, present)                    # (5, 216, 288)
    dense = combine(w, guides, present)                   # Strands, ~25K

Low-frequency code
    The paper keeps the frequency bands below ``f_i = 8``. Here the code is
    in Cartesian form, ``(Re F, Im F)`` of bands 0..7 for each of the 3
    segments and 3 axes: 144 values per strand, linear in the strand's
    points (so the code of a blend is the blend of the codes, which is what
    the discriminator sees of a generated map). Input channels: 5 x 144 + 4
    distances + 4 flags + 4 disagreements = 732 (the paper: 5 x 72 + 4 = 364).

Network (widths and kernel are config fields; the defaults are sized for a
2-core CPU, the paper's values in the comments)
    12 convolutions: 1x1 in; then [k x k, 1x1] and three residual groups
    [1x1, k x k, 1x1] (layers 4-6, 7-9, 10-11 + 12 in Table 8), each
    convolution followed by a normalisation and LeakyReLU except the last.
    The last layer is zero-initialised and its fifth channel offset by one,
    so an untrained upsampler is exactly bilinear interpolation.

Normalisation (``norm``)
    The paper uses instance normalisation. Its statistics are those of the
    whole map, so a network trained on crops (as ours is, on a CPU) sees
    different statistics on the full map at inference. The default ``"pixel"``
    normalises each texel's feature vector over channels (a per-texel layer
    norm), which is the same on a crop and on the full map; ``"instance"`` is
    the paper's, for training on full maps.

The discriminator has the same structure; its input is a strand map (the
144-value code of each dense texel's strand, standardised, plus the texel's
mask) and its output a score map.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from prior import GroomfitError
from prior.freq_code import NUM_POINTS, NUM_SEGMENTS, SEGMENT_SIZE
from prior.guide_grid import guide_map, neighbours
from prior.head import DENSE_RES

LOW_BANDS = 8  # the paper's cut-off f_i
CODE_CHANNELS = NUM_SEGMENTS * 3 * LOW_BANDS * 2  # 144
INPUT_CHANNELS = 5 * CODE_CHANNELS + 12  # 732
WEIGHTS_FILE = "upsampler.safetensors"
VALIDATION_SEEDS = 1
"""Test seeds per category (the first ones) the trainer picks its checkpoint on;
:func:`prior.evaluate.upsampler_penetration` and the figures use the next ones."""
NORMS = ("pixel", "instance")


def low_frequency_code(strands: torch.Tensor, bands: int = LOW_BANDS) -> torch.Tensor:
    """Cartesian low-frequency code of strands.

    Args:
        strands: ``(..., 100, 3)`` points (metres), root first.
        bands: frequency bands kept per segment and axis (paper ``f_i`` = 8).

    Returns:
        ``(..., 3 * 3 * bands * 2)``: ``(Re, Im)`` of the real FFT of each
        segment's point differences, laid out ``(segment, axis, band, re/im)``;
        metres, linear in the points and independent of the root position.
    """
    if strands.ndim < 2 or strands.shape[-2:] != (NUM_POINTS, 3):
        raise ValueError(f"strands must be (..., {NUM_POINTS}, 3), got {tuple(strands.shape)}")
    batch = strands.shape[:-2]
    d = strands[..., 1:, :] - strands[..., :-1, :]
    d = d.reshape(*batch, NUM_SEGMENTS, SEGMENT_SIZE, 3).transpose(-1, -2)
    spec = torch.fft.rfft(d, dim=-1)[..., :bands]  # (..., 3, 3, bands)
    return torch.view_as_real(spec).reshape(*batch, NUM_SEGMENTS * 3 * bands * 2)


def code_offsets(code: torch.Tensor) -> torch.Tensor:
    """Root-relative points ``(..., 100, 3)`` (metres) of a low-frequency code
    ``(..., 3 * 3 * bands * 2)`` (the inverse of :func:`low_frequency_code`
    with the higher bands zero); linear, differentiable."""
    bands = code.shape[-1] // (NUM_SEGMENTS * 3 * 2)
    if code.shape[-1] != NUM_SEGMENTS * 3 * bands * 2 or bands < 1:
        raise ValueError(
            f"code must be (..., {NUM_SEGMENTS * 3 * 2} x bands), got {tuple(code.shape)}"
        )
    batch = code.shape[:-1]
    spec = torch.view_as_complex(code.reshape(*batch, NUM_SEGMENTS, 3, bands, 2).contiguous())
    d = torch.fft.irfft(spec, n=SEGMENT_SIZE, dim=-1)  # missing bands are zero
    d = d.transpose(-1, -2).reshape(*batch, NUM_SEGMENTS * SEGMENT_SIZE, 3)
    return torch.cat([torch.zeros_like(d[..., :1, :]), d.cumsum(-2)], dim=-2)


def neighbour_features(
    codes: torch.Tensor, present: torch.Tensor, index: torch.Tensor, weights: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per dense texel: the neighbours' codes, their presence and the bilinear blend.

    Args:
        codes: ``(B, T, C)`` guide codes (any per-strand feature, linear blends).
        present: ``(B, T)`` bool, False where bald.
        index, weights: ``(D, 4)`` of :class:`prior.guide_grid.Neighbours` (or of
            a subset of its texels).

    Returns:
        ``(B, D, 4, C)`` neighbour codes (0 where missing), ``(B, D, 4)`` float
        presence and ``(B, D, C)`` their bilinear blend (weights renormalised
        over the present ones; 0 where none is).
    """
    if codes.ndim != 3 or present.shape != codes.shape[:2]:
        raise ValueError(f"codes (B, T, C) and present (B, T) expected, got "
                         f"{tuple(codes.shape)} and {tuple(present.shape)}")  # fmt: skip
    idx = index.to(codes.device)
    safe = idx.clamp(min=0)
    here = (present[:, safe] & (idx >= 0)).float()  # (B, D, 4)
    x = codes[:, safe] * here[..., None]  # (B, D, 4, C)
    bil = weights.to(codes.device) * here
    bil = bil / bil.sum(-1, keepdim=True).clamp(min=1e-12)
    return x, here, torch.einsum("bdk,bdkc->bdc", bil, x)


def blend_codes(weights5: torch.Tensor, x: torch.Tensor, here: torch.Tensor,
                bilinear: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """Codes of ``Y = sum_i a_i X_i + a_5 B(X)`` per dense texel.

    Args:
        weights5: ``(B, D, 5)`` weights; a missing neighbour's weight moves
            onto the bilinear channel (as :func:`prior.densify.combine` does).
        x, here, bilinear: from :func:`neighbour_features`.

    Returns:
        ``(B, D, C)``.
    """
    a = weights5[..., :4] * here
    a5 = weights5[..., 4] + (weights5[..., :4] * (1.0 - here)).sum(-1)
    return torch.einsum("bdk,bdkc->bdc", a, x) + a5[..., None] * bilinear


@dataclass
class UpsamplerConfig:
    width: int = 32  # paper: 128
    kernel: int = 5  # paper: 13
    norm: str = "pixel"  # paper: instance (see the module docstring)
    bands: int = LOW_BANDS

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> UpsamplerConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def validate(self) -> UpsamplerConfig:
        if self.norm not in NORMS:
            raise GroomfitError(f"norm must be one of {', '.join(NORMS)}, not {self.norm!r}")
        if self.kernel < 1 or self.kernel % 2 == 0:
            raise GroomfitError(f"kernel must be an odd number >= 1, not {self.kernel}")
        if self.width < 1 or not 1 <= self.bands <= SEGMENT_SIZE // 2 + 1:
            raise GroomfitError(f"bad upsampler config {self}")
        return self


class _PixelNorm(nn.Module):
    """Per-texel layer norm over channels (the same on a crop and on the full map)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mu = x.mean(1, keepdim=True)
        var = x.var(1, keepdim=True, unbiased=False)
        y = (x - mu) * torch.rsqrt(var + 1e-5)
        return y * self.weight[:, None, None] + self.bias[:, None, None]


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "instance":
        return nn.InstanceNorm2d(channels, affine=True)
    return _PixelNorm(channels)


class _Conv(nn.Module):
    """Convolution + normalisation + LeakyReLU(0.2)."""

    def __init__(self, cin: int, cout: int, kernel: int, norm: str) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, padding=kernel // 2)
        self.norm = _norm(norm, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(self.norm(self.conv(x)), 0.2)


class ConvNet12(nn.Module):
    """Table 8's 12 convolutions: ``(B, cin, H, W) -> (B, cout, H, W)`` (any H, W)."""

    def __init__(self, cin: int, cout: int, cfg: UpsamplerConfig) -> None:
        super().__init__()
        w, k, n = cfg.width, cfg.kernel, cfg.norm
        self.head = nn.Sequential(_Conv(cin, w, 1, n), _Conv(w, w, k, n), _Conv(w, w, 1, n))
        self.groups = nn.ModuleList(
            [
                nn.Sequential(_Conv(w, w, 1, n), _Conv(w, w, k, n), _Conv(w, w, 1, n)),
                nn.Sequential(_Conv(w, w, 1, n), _Conv(w, w, k, n), _Conv(w, w, 1, n)),
                nn.Sequential(_Conv(w, w, 1, n), _Conv(w, w, k, n)),
            ]
        )
        self.out = nn.Conv2d(w, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.head(x)
        for g in self.groups:
            h = h + g(h)
        return self.out(h)


class Upsampler(nn.Module):
    """The generator: input features ``(B, 732, H, W)`` -> weight maps ``(B, 5, H, W)``.

    ``code_mean``/``code_std`` (``(C,)``, metres) standardise the codes of the
    input; they are fitted to the training guides and stored with the weights.
    """

    def __init__(self, cfg: UpsamplerConfig | None = None) -> None:
        super().__init__()
        self.cfg = c = (cfg or UpsamplerConfig()).validate()
        channels = NUM_SEGMENTS * 3 * c.bands * 2
        self.net = ConvNet12(5 * channels + 12, 5, c)
        nn.init.zeros_(self.net.out.weight)
        nn.init.zeros_(self.net.out.bias)
        self.register_buffer("code_mean", torch.zeros(channels))
        self.register_buffer("code_std", torch.ones(channels))
        self.register_buffer("offset", torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0]))

    @property
    def code_channels(self) -> int:
        return self.code_mean.numel()

    def standardise(self, codes: torch.Tensor) -> torch.Tensor:
        return (codes - self.code_mean) / self.code_std

    def features(self, codes: torch.Tensor, present: torch.Tensor, index: torch.Tensor,
                 weights: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """Per-texel input ``(B, D, 732)`` from guide codes ``(B, T, C)`` (metres,
        :func:`low_frequency_code`), ``present (B, T)`` and the ``(D, 4)``
        neighbour index, bilinear weights and distances of the D texels."""
        x, here, bil = neighbour_features(codes, present, index, weights)
        z = self.standardise(x) * here[..., None]
        zb = self.standardise(bil) * here.amax(-1, keepdim=True)
        b, d = here.shape[:2]
        dist = distance.to(codes.device).expand(b, d, 4)
        disagree = (z - zb[:, :, None]).pow(2).mean(-1).sqrt() * here
        return torch.cat([z.reshape(b, d, -1), zb, dist, here, disagree], dim=-1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if features.ndim != 4 or features.shape[1] != 5 * self.code_channels + 12:
            raise ValueError(f"features must be (B, {5 * self.code_channels + 12}, H, W), "
                             f"got {tuple(features.shape)}")  # fmt: skip
        return self.net(features) + self.offset[:, None, None]

    @torch.no_grad()
    def weight_map(self, guides, present: torch.Tensor | None = None, *, texels=None,
                   head=None) -> torch.Tensor:  # fmt: skip
        """The ``(5, 216, 288)`` weight map for one groom's guides (anything
        :func:`prior.guide_grid.guide_map` takes), for :func:`prior.densify.combine`."""
        gmap = guide_map(guides, present, texels, head)
        nb = neighbours(DENSE_RES, head)
        dev = self.code_mean.device
        codes = low_frequency_code(gmap.strands.to(dev), self.cfg.bands)[None]
        per_texel = self.features(codes, gmap.present.to(dev)[None], nb.index, nb.weights,
                                  nb.distance)  # fmt: skip
        w = self(nb.scatter(per_texel))
        mask = nb.scatter(torch.ones(1, len(nb), 1, device=dev))
        return (w * mask + (1 - mask) * self.offset[:, None, None])[0].cpu()

    @classmethod
    def load(cls, path: str | Path | None = None) -> Upsampler:
        """The shipped ``prior/weights/upsampler.safetensors`` (or ``path``)."""
        from safetensors import safe_open

        from prior.weights import WEIGHTS_DIR

        path = Path(path) if path is not None else WEIGHTS_DIR / WEIGHTS_FILE
        if not path.is_file():
            raise GroomfitError(f"no upsampler weights at {path}: train them with "
                                "`groomfit train upsampler` or densify with --no-neural")  # fmt: skip
        try:
            with safe_open(str(path), "pt") as f:
                meta = json.loads((f.metadata() or {})["groomfit"])
                tensors = {k: f.get_tensor(k) for k in f.keys()}
            if meta.get("network") != "upsampler":
                raise GroomfitError(
                    f"{path}: holds {meta.get('network')!r} weights, not the upsampler"
                )
            cfg = UpsamplerConfig.from_dict(meta["config"])
        except GroomfitError:
            raise
        except Exception as e:  # safetensors and json raise their own types
            raise GroomfitError(f"{path}: not upsampler weights ({e})") from None
        model = cls(cfg)
        try:
            model.load_state_dict(tensors)
        except RuntimeError as e:
            raise GroomfitError(f"{path}: weights do not fit the config ({e})") from None
        return model.eval()


@lru_cache(maxsize=1)
def shipped_upsampler() -> Upsampler:
    """The shipped upsampler, loaded once per process."""
    return Upsampler.load()


class Discriminator(nn.Module):
    """Strand maps ``(B, C + 1, H, W)`` (standardised codes + the texel mask) -> scores ``(B, 1, H, W)``."""

    def __init__(self, cfg: UpsamplerConfig | None = None) -> None:
        super().__init__()
        c = (cfg or UpsamplerConfig()).validate()
        self.net = ConvNet12(NUM_SEGMENTS * 3 * c.bands * 2 + 1, 1, c)

    def forward(self, strand_map: torch.Tensor) -> torch.Tensor:
        return self.net(strand_map)
