"""Training the neural upsampler (``groomfit train upsampler``).

Data: pairs of one recipe groom grown twice with the same seed, on the 320
guide texels and on the ~25,670 dense texels (``prior.synth.generate(...,
roots="dense")``): the guides are the input, the dense groom is the "real"
strand map of the discriminator. The pairs are generated into
``OUT/pairs/`` on the first run (~7 s per groom on one core) and reused by
later runs and ``--resume``.

Each ``pairs/<split>-<category>-<seed>.npz``:

==============  ================  ==============================================
key             shape, dtype      meaning
==============  ================  ==============================================
guides          (T, 100, 3) f32   guide strands on the guide texels (metres)
present         (T,) bool         False where bald
truth_codes     (D, 144) f16      low-frequency code of the dense strand per texel
truth_present   (D,) bool         False where the dense groom is bald
==============  ================  ==============================================

Losses (paper Eq. 5-6, Wasserstein with the squared-score regulariser):
``L_D = D(H) - D(X) + D(H)^2 + D(X)^2`` and ``L_G = -D(H) + lambda_G (|W_5 - 1|
+ sum_i |W_i| + |sum W - 1|)`` with lambda_G = 0.1, averaged over the texels
with hair. Our recipes give what the paper's database did not: the true dense
strand at every texel. ``rec_weight`` adds an L1 term between the generated
and the true strands (mean point distance in mm of their low-frequency
codes; the truth averaged over 3 x 3 texels, so the per-strand detail that
no upsampler can predict does not drown the signal at partings); 0 is the
paper's pure GAN. Both networks
step together on one Adam (the generator's term reads the discriminator
through detached parameters, so each network only follows its own loss; the
shared loop clips their gradients together), at a fixed learning rate (the
paper's 1e-4 by default; the shipped run used 5e-4). Training runs on random
crops in densification's scalp frame (each neighbour's code turned from its
guide's scalp normal to the dense texel's and lifted to its guide's
clearance, as :func:`prior.densify.upsample` turns and lifts the strands;
the lifts are computed once per pair when the pairs are loaded), with zero
padding at the crop borders that the full map does not have (a known
mismatch). ``pen_weight`` adds the mean depth (mm)
inside the head of the generated strands' points (the low-frequency strands,
grown from the dense roots; head SDF), so that the weights learn to avoid
the blends that cut into the head (paper Table 4's penetration rate).
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.func import functional_call
from torch.nn import functional as F
from tqdm import tqdm

from prior import GroomfitError
from prior.densify import ROOT_OFFSET, guide_clearance, minimal_rotations, transported_neighbours
from prior.freq_code import NUM_SEGMENTS
from prior.guide_grid import GuideMap, neighbours
from prior.head import DENSE_RES, GUIDE_RES, template_head
from prior.refine import CLEARANCE
from prior.sdf import penetration_depth
from prior.synth import RECIPES, generate
from prior.synth.dataset import split_seeds
from prior.train.loop import LoopConfig, distributed, load_best, run_loop, save_weights, step_seed
from prior.upsampler import (
    VALIDATION_SEEDS,
    Discriminator,
    Upsampler,
    UpsamplerConfig,
    blend_codes,
    code_offsets,
    low_frequency_code,
    neighbour_features,
)

PAIRS_VERSION = 1


# --------------------------------------------------------------------------- data


def make_pair(category: str, seed: int) -> dict[str, np.ndarray]:
    """The arrays of one training pair (see the module docstring)."""
    head = template_head()
    g = generate(category, seed, roots="guide", head=head)
    scalp = head.scalp(GUIDE_RES)
    texels = np.argwhere(scalp.mask)
    index = {tuple(t): i for i, t in enumerate(texels)}
    rows = np.array([index[tuple(t)] for t in g.texels], dtype=np.int64)
    guides = np.zeros((len(texels), 100, 3), dtype=np.float32)
    guides[rows] = g.strands.points.numpy()
    present = np.zeros(len(texels), dtype=bool)
    present[rows] = True
    d = generate(category, seed, roots="dense", head=head)
    nb = neighbours(DENSE_RES, head)
    lookup = np.full(DENSE_RES, -1, dtype=np.int64)
    lookup[tuple(nb.texels.numpy().T)] = np.arange(len(nb))
    drows = lookup[d.texels[:, 0], d.texels[:, 1]]
    if (drows < 0).any():
        raise GroomfitError(f"{category}/{seed}: dense strands off the dense scalp")
    truth = np.zeros((len(nb), low_frequency_code(d.strands.points[:1]).shape[-1]), np.float16)
    truth[drows] = low_frequency_code(d.strands.points).numpy().astype(np.float16)
    truth_present = np.zeros(len(nb), dtype=bool)
    truth_present[drows] = True
    return {"guides": guides, "present": present, "truth_codes": truth,
            "truth_present": truth_present, "version": np.array(PAIRS_VERSION)}  # fmt: skip


def _pair_job(args) -> str:
    path, category, seed = args
    torch.set_num_threads(1)
    arrays = make_pair(category, seed)
    tmp = Path(path).with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    return str(path)


def pair_paths(folder: Path, split: str, per_category: int,
               categories: list[str] | None = None) -> list[tuple[Path, str, int]]:  # fmt: skip
    return [
        (folder / f"{split}-{c}-{s}.npz", c, s)
        for c in (categories or list(RECIPES))
        for s in split_seeds(split, per_category)
    ]


def build_pairs(folder: str | Path, split: str, per_category: int, workers: int = 1,
                categories: list[str] | None = None) -> list[Path]:  # fmt: skip
    """Generate the missing pairs of a split into ``folder`` (existing ones are kept)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = pair_paths(folder, split, per_category, categories)
    todo = [j for j in jobs if not j[0].exists()]
    if todo:
        bar = tqdm(total=len(todo), desc=f"pairs ({split})", unit="groom", file=sys.stderr)
        if workers > 1:
            with ProcessPoolExecutor(workers) as pool:
                for _ in pool.map(_pair_job, todo):
                    bar.update()
        else:
            for j in todo:
                _pair_job(j)
                bar.update()
        bar.close()
    return [j[0] for j in jobs]


@dataclass
class Pair:
    codes: torch.Tensor  # (T, C) guide codes, metres
    present: torch.Tensor  # (T,) bool
    truth: torch.Tensor  # (D, C) float32 metres
    truth_present: torch.Tensor  # (D,) bool
    guides: torch.Tensor  # (T, 100, 3)
    # densify's clearance lift of the transported neighbours, as code changes
    # (the codes are linear): row of lift_codes per (texel, corner), -1 = not lifted
    lift_index: torch.Tensor | None = None  # (D, 4) long
    lift_codes: torch.Tensor | None = None  # (M, C) float32 metres


def training_pair(guides: torch.Tensor, present: torch.Tensor, truth: torch.Tensor,
              truth_present: torch.Tensor, bands: int, head=None) -> Pair:  # fmt: skip
    """A training :class:`Pair` with the clearance lift that :func:`prior.densify.upsample`
    applies to each transported neighbour (``keep_clearance``), precomputed once."""
    head = head or template_head()
    nb = neighbours(DENSE_RES, head)
    gmap = GuideMap(guides, present)
    floor = guide_clearance(gmap, head)
    index = torch.full((len(nb), 4), -1, dtype=torch.long)
    codes, rows = [], 0
    for s in range(0, len(nb), 4096):
        sel = torch.arange(s, min(s + 4096, len(nb)))
        plain = transported_neighbours(gmap, nb, sel, "scalp", None, head)
        lift = transported_neighbours(gmap, nb, sel, "scalp", floor, head) - plain
        moved = lift.abs().amax((-2, -1)) > 0  # (n, 4); never an unused corner
        n = int(moved.sum())
        if n:  # (an empty FFT is an error in MKL)
            index[s : s + len(sel)][moved] = torch.arange(rows, rows + n)
            codes.append(low_frequency_code(lift[moved], bands))
            rows += n
    guide_codes = low_frequency_code(guides, bands)
    lift_codes = torch.cat(codes) if codes else guide_codes.new_zeros(0, guide_codes.shape[-1])
    return Pair(guide_codes, present, truth, truth_present, guides, index, lift_codes)


def load_pair(path: Path, bands: int) -> Pair:
    with np.load(path) as z:
        if int(z["version"]) != PAIRS_VERSION:
            raise GroomfitError(f"{path}: pairs of another version; delete the pairs folder")
        guides = torch.from_numpy(z["guides"])
        truth = torch.from_numpy(z["truth_codes"].astype(np.float32))
        present = torch.from_numpy(z["present"])
        truth_present = torch.from_numpy(z["truth_present"])
    if truth.shape[-1] != low_frequency_code(guides[:1], bands).shape[-1]:
        raise GroomfitError(f"{path}: pairs were made with another number of bands")
    return training_pair(guides, present, truth, truth_present, bands)


# --------------------------------------------------------------------------- model + losses


@dataclass
class UpsamplerLossConfig:
    gan_weight: float = 1.0  # 0: supervised only
    reg_weight: float = 0.1  # lambda_G (paper Eq. 6)
    rec_weight: float = (
        0.1  # x the mean point distance (mm) to the true dense strands (0 = the paper's pure GAN)
    )
    rec_smooth: int = 3  # the L1 compares with the truth averaged over k x k texels (1 = raw)
    pen_weight: float = 1.0  # x the mean depth (mm) of the generated strands' points in the head


class UpsamplerGAN(nn.Module):
    """Generator + discriminator; ``forward(batch) -> losses`` (one module, so
    one optimiser, checkpoint and DDP wrapper serve both)."""

    def __init__(self, cfg: UpsamplerConfig, loss: UpsamplerLossConfig) -> None:
        super().__init__()
        self.generator = Upsampler(cfg)
        # only with an adversarial term: DDP wants every parameter to get a gradient
        self.discriminator = Discriminator(cfg) if loss.gan_weight > 0 else None
        self.loss = loss

    def _sdf(self):
        if not hasattr(self, "_head_sdf"):  # not a buffer: no part of the weights
            self._head_sdf = template_head().sdf
        return self._head_sdf

    def strand_map(self, codes: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``(B, C, h, w)`` metres + ``(B, 1, h, w)`` mask -> the discriminator's input."""
        z = self.generator.standardise(codes.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
        return torch.cat([z * mask, mask], dim=1)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        g = self.generator
        w = g(batch["features"])  # (B, 5, h, w)
        b, _, h, wd = w.shape
        flat = w.permute(0, 2, 3, 1).reshape(b, h * wd, 5)
        x = batch["x"].permute(0, 3, 4, 1, 2).reshape(b, h * wd, 4, -1)
        here = batch["here"].permute(0, 2, 3, 1).reshape(b, h * wd, 4)
        bil = batch["bilinear"].permute(0, 2, 3, 1).reshape(b, h * wd, -1)
        gen = blend_codes(flat, x, here, bil).reshape(b, h, wd, -1).permute(0, 3, 1, 2)
        mask = batch["mask"]  # (B, 1, h, w): dense texels with hair in the truth
        n = mask.sum().clamp(min=1.0)
        out: dict[str, torch.Tensor] = {}
        total = w.new_zeros(())
        if self.discriminator is not None:
            fake = self.strand_map(gen, mask)
            real = self.strand_map(batch["truth"], mask)
            d_fake = self.discriminator(fake.detach())
            d_real = self.discriminator(real)
            out["d"] = ((d_fake - d_real + d_fake**2 + d_real**2) * mask).sum() / n
            frozen = {k: v.detach() for k, v in self.discriminator.named_parameters()}
            out["adv"] = -(functional_call(self.discriminator, frozen, (fake,)) * mask).sum() / n
            total = total + out["d"] + self.loss.gan_weight * out["adv"]
        scalp = batch["scalp"]
        s = scalp.sum().clamp(min=1.0)
        reg = ((w[:, 4:5] - 1).abs() + w[:, :4].abs().sum(1, keepdim=True)
               + (w.sum(1, keepdim=True) - 1).abs())  # fmt: skip
        out["reg"] = (reg * scalp).sum() / s
        total = total + self.loss.reg_weight * out["reg"]
        target = batch["truth"]
        k = self.loss.rec_smooth
        if k > 1:  # average out the per-strand detail no upsampler can predict
            pool = lambda t: F.avg_pool2d(t, k, 1, k // 2, count_include_pad=False)  # noqa: E731
            target = pool(target * mask) / pool(mask).clamp(min=1e-6)
        # mean point distance (mm) of the two codes' strands from a common root
        # (in standardised code units the faint high bands would dominate)
        diff = (gen - target).permute(0, 2, 3, 1)
        dist = code_offsets(diff).norm(dim=-1).mean(-1) * 1000.0  # (B, h, w)
        out["rec"] = (dist[:, None] * mask).sum() / n
        if self.loss.rec_weight > 0:
            total = total + self.loss.rec_weight * out["rec"]
        if self.loss.pen_weight > 0:
            out["pen"] = penetration_mm(gen, batch["roots"], mask, self._sdf())
            total = total + self.loss.pen_weight * out["pen"]
        out["total"] = total
        return out


def penetration_mm(codes: torch.Tensor, roots: torch.Tensor, mask: torch.Tensor, sdf,
                   stride: int = 3) -> torch.Tensor:  # fmt: skip
    """Mean depth (mm) inside the head of the strands of low-frequency ``codes
    (B, C, h, w)`` grown from ``roots (B, 3, h, w)`` (metres), over every
    ``stride``-th point and the texels of ``mask (B, 1, h, w)``; 0 outside.
    Differentiable in the codes (the SDF grid is trilinear)."""
    pts = code_offsets(codes.permute(0, 2, 3, 1))[..., 1::stride, :]  # (B, h, w, P, 3)
    pts = pts + roots.permute(0, 2, 3, 1)[..., None, :]
    depth = penetration_depth(sdf, pts, CLEARANCE)
    m = mask[:, 0]
    return (depth.mean(-1) * m).sum() * 1000.0 / m.sum().clamp(min=1.0)


def _scatter(values: torch.Tensor, texels: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(D', C)`` values at crop ``texels (D', 2)`` -> ``(C, h, w)`` (0 elsewhere)."""
    out = values.new_zeros(values.shape[-1], *size)
    out[:, texels[:, 0], texels[:, 1]] = values.T
    return out


def crop_maps(pair: Pair, nb, model: Upsampler, r0: int, c0: int,
              size: tuple[int, int]) -> dict[str, torch.Tensor]:  # fmt: skip
    """The tensors of one ``size`` crop at ``(r0, c0)`` of a pair's dense map:
    ``features (732, h, w)``, neighbour codes ``x (4, C, h, w)`` and presence
    ``here (4, h, w)``, ``bilinear (C, h, w)``, ``truth (C, h, w)`` (metres),
    ``mask`` (truth has hair) and ``scalp`` ``(1, h, w)``."""
    t = nb.texels
    inside = (t[:, 0] >= r0) & (t[:, 0] < r0 + size[0]) & (t[:, 1] >= c0) & (t[:, 1] < c0 + size[1])
    sel = torch.nonzero(inside)[:, 0]
    local = t[sel] - torch.tensor([r0, c0])
    codes, present = pair.codes[None], pair.present[None]
    x, here, bil = scalp_frame_neighbours(pair, nb, sel)
    feats = model.features(codes, present, nb.index[sel], nb.weights[sel], nb.distance[sel])
    n = len(sel)
    roots = nb.roots[sel] + ROOT_OFFSET * nb.normals[sel]
    return {
        "features": _scatter(feats[0], local, size),
        "roots": _scatter(roots, local, size),
        "x": _scatter(x[0].reshape(n, -1), local, size).reshape(4, -1, *size),
        "here": _scatter(here[0], local, size),
        "bilinear": _scatter(bil[0], local, size),
        "truth": _scatter(pair.truth[sel], local, size),
        "mask": _scatter(pair.truth_present[sel, None].float(), local, size),
        "scalp": _scatter(torch.ones(n, 1), local, size),
    }


def scalp_frame_neighbours(pair: Pair, nb, sel: torch.Tensor):
    """:func:`prior.upsampler.neighbour_features` of the dense texels ``sel`` with
    each neighbour's code turned as densification turns its strand (scalp
    frame: the minimal rotation of the guide's scalp normal onto the dense
    texel's; the codes are linear per axis, so the rotation acts on their xyz)
    and lifted as densification lifts it (``pair.lift_codes``, when set)."""
    x, here, _ = neighbour_features(pair.codes[None], pair.present[None], nb.index[sel],
                                    nb.weights[sel])  # fmt: skip
    idx = nb.index[sel].clamp(min=0)
    rot = minimal_rotations(nb.guide_normals[idx], nb.normals[sel][:, None])  # (n, 4, 3, 3)
    c = x.shape[-1]
    xs = x.reshape(1, len(sel), 4, NUM_SEGMENTS, 3, c // (NUM_SEGMENTS * 3))
    x = torch.einsum("dkij,bdksjf->bdksif", rot, xs).reshape(1, len(sel), 4, c)
    if pair.lift_index is not None:
        row = pair.lift_index[sel]
        lifted = row >= 0
        x[0][lifted] += pair.lift_codes[row[lifted]]
    bil = nb.weights[sel] * here[0]
    bil = bil / bil.sum(-1, keepdim=True).clamp(min=1e-12)
    return x, here, torch.einsum("dk,bdkc->bdc", bil, x)


def disagreement(pair: Pair, nb) -> torch.Tensor:
    """``(D,)`` per dense texel: the largest distance (mm) between a present
    neighbour's strand and the neighbours' bilinear blend (large across partings)."""
    x, here, bil = neighbour_features(pair.codes[None], pair.present[None], nb.index, nb.weights)
    off = code_offsets(x - bil[:, :, None]).norm(dim=-1).mean(-1)[0] * 1000.0  # (D, 4)
    return (off * here[0]).amax(-1)


def random_crops(pairs: list[Pair], crop: tuple[int, int], nb, model: Upsampler,
                 gen: torch.Generator, focus: list[torch.Tensor] | None = None,
                 ) -> dict[str, torch.Tensor]:  # fmt: skip
    """One crop per pair, centred on a random scalp texel (clamped to the map);
    with ``focus`` (per pair ``(D,)`` weights), every other crop centre is
    drawn in proportion to them instead."""
    h, w = nb.resolution
    size = (min(crop[0], h), min(crop[1], w))
    out: dict[str, list] = {}
    for i, p in enumerate(pairs):
        if focus is not None and i % 2 == 1:
            centre = int(torch.multinomial(focus[i], 1, generator=gen))
        else:
            centre = int(torch.randint(len(nb), (1,), generator=gen))
        t = nb.texels[centre]
        r0 = int(min(max(int(t[0]) - size[0] // 2, 0), h - size[0]))
        c0 = int(min(max(int(t[1]) - size[1] // 2, 0), w - size[1]))
        for k, v in crop_maps(p, nb, model, r0, c0, size).items():
            out.setdefault(k, []).append(v)
    return {k: torch.stack(v) for k, v in out.items()}


def fit_code_statistics(model: Upsampler, pairs: list[Pair]) -> None:
    """Per-channel mean/std of the present training guides' codes (metres)."""
    c = torch.cat([p.codes[p.present] for p in pairs]).double()
    model.code_mean.copy_(c.mean(0).float())
    model.code_std.copy_(c.std(0).clamp(min=1e-6).float())


# --------------------------------------------------------------------------- evaluation


@torch.no_grad()
def texel_error_mm(model: Upsampler, pair: Pair, method: str = "neural") -> float:
    """Mean vertex distance (mm) between the upsampled and the true dense
    strands at the same texels, through their low-frequency codes decoded
    from a common root (the codes are what the upsampler controls)."""
    from prior.densify import method_weights

    nb = neighbours(DENSE_RES)
    w = model.weight_map(pair.guides, pair.present) if method == "neural" else \
        method_weights(method)  # fmt: skip
    x, here, bil = scalp_frame_neighbours(pair, nb, torch.arange(len(nb)))
    gen = blend_codes(nb.gather(w[None]), x, here, bil)[0]
    keep = pair.truth_present & here[0].any(-1)
    return float(code_offsets(gen[keep] - pair.truth[keep]).norm(dim=-1).mean() * 1000.0)


# --------------------------------------------------------------------------- training


def train_upsampler(
    out_dir: str | Path,
    cfg: UpsamplerConfig | None = None,
    loss: UpsamplerLossConfig | None = None,
    loop: LoopConfig | None = None,
    per_category: int = 3,
    test_per_category: int = VALIDATION_SEEDS,
    batch: int = 4,
    crop: tuple[int, int] = (64, 96),
    workers: int = 1,
    resume: bool = False,
    categories: list[str] | None = None,
) -> tuple[Upsampler, dict]:
    """Generate the pairs (if missing) and train; returns the best generator and the run state."""
    cfg = (cfg or UpsamplerConfig()).validate()
    loss = loss or UpsamplerLossConfig()
    loop = loop or LoopConfig(lr=1e-4, plateau_patience=10**9, eval_every=200)
    out_dir = Path(out_dir)
    rank, world = distributed()
    torch.manual_seed(loop.seed)
    ckpt = out_dir / "checkpoint.pt"
    if ckpt.exists() and not resume:  # before the pairs: making them takes minutes
        raise GroomfitError(f"{out_dir} already holds a run; pass --resume to continue it "
                            "or choose a new -o")  # fmt: skip
    if resume and not ckpt.exists():
        raise GroomfitError(f"{ckpt}: nothing to resume (no checkpoint yet)")
    folder = out_dir / "pairs"
    if rank == 0:  # one process writes the pairs, the others wait for them
        build_pairs(folder, "train", per_category, workers, categories)
        build_pairs(folder, "test", test_per_category, workers, categories)
    if world > 1:
        torch.distributed.barrier()
    train_paths = [p for p, _, _ in pair_paths(folder, "train", per_category, categories)]
    test_paths = [p for p, _, _ in pair_paths(folder, "test", test_per_category, categories)]
    # loading computes each pair's clearance lift (~1-2 s a pair on one core)
    bar = tqdm(train_paths + test_paths, desc="pairs (load)", unit="groom", file=sys.stderr,
               disable=rank != 0)  # fmt: skip
    loaded = [load_pair(p, cfg.bands) for p in bar]
    train, test = loaded[: len(train_paths)], loaded[len(train_paths) :]
    model = UpsamplerGAN(cfg, loss)
    fit_code_statistics(model.generator, train)
    nb = neighbours(DENSE_RES)
    gen = torch.Generator()
    # half the crops centre on texels whose neighbours disagree (partings, crowns):
    # the few places where an upsampler can beat bilinear interpolation
    focus = [disagreement(p, nb) + 1e-3 for p in train]

    def step(m, i: int) -> dict[str, torch.Tensor]:
        gen.manual_seed(step_seed(loop.seed, i, rank))
        pick = [int(j) for j in torch.randint(len(train), (batch,), generator=gen)]
        with torch.no_grad():
            crops = random_crops([train[j] for j in pick], crop, nb, model.generator, gen,
                                 [focus[j] for j in pick])  # fmt: skip
        return m(crops)

    def evaluate(m) -> dict[str, float]:
        errs = [texel_error_mm(model.generator, p) for p in test]
        return {"val": float(np.mean(errs))}

    config = {"model": cfg.to_dict(), "loss": asdict(loss), "loop": asdict(loop), "batch": batch,
              "crop": list(crop), "per_category": per_category,
              "test_per_category": test_per_category, "pairs_version": PAIRS_VERSION,
              "categories": categories or list(RECIPES)}  # fmt: skip
    state = run_loop(model, step, evaluate, out_dir, loop, "upsampler", config, resume,
                     plot_keys=("total", "d", "adv", "rec", "reg", "pen", "val"))  # fmt: skip
    load_best(model, out_dir)
    return model.generator.eval(), state


def export_upsampler(model: Upsampler, state: dict, run_dir: str | Path, ship: bool = False,
                     penetration: dict | None = None,
                     categories: list[str] | None = None) -> dict:  # fmt: skip
    """Write ``RUN/model.safetensors`` (the generator, its config and metrics in
    the metadata); ``ship`` copies it to ``prior/weights/upsampler.safetensors``
    and records it in the manifest. ``penetration``: :func:`prior.evaluate.upsampler_penetration`;
    ``categories``: those trained on (default all)."""
    from prior.train.export import write_run_weights

    metrics = {"texel_err_mm": float(state["best_val"])}
    if penetration is not None:
        m = penetration["mean"]
        metrics |= {"upsampler_penetration_permille": m["neural_strand"],
                    "nn_penetration_permille": m["nearest_strand"],
                    "bilinear_penetration_permille": m["bilinear_strand"],
                    "penetration_grooms": penetration["grooms"]}  # fmt: skip
    meta = {
        "network": "upsampler",
        "config": model.cfg.to_dict(),
        "metrics": metrics,
        "data": {
            "format": "recipe pairs",
            "version": PAIRS_VERSION,
            "categories": sorted(categories or RECIPES),
        },  # fmt: skip
        "steps": int(state["step"]),
        "minutes": round(state["seconds"] / 60, 1),
    }
    return write_run_weights(run_dir, meta, lambda path, m: save_weights(model, path, m), ship)
