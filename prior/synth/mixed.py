"""Mixed grooms: recipes combined across the scalp, with real-hair variation.

The 28 recipes each make one clean family of hairstyles; people's hair mixes
them (a fringe from one cut, the back from another, a parting at any angle),
is longer, has spiral waves whose phase varies by clump, flyaways and strands
that cross their neighbours, and has been combed, blown or pushed around as a
whole. The ``mixed`` category (:data:`MIXED`) grows such grooms:

1. **Parts.** 1-3 recipes, each with its own sampled parameters, own a region
   of the scalp. The regions are cut by a smooth field with a noisy boundary:
   a parting line at any angle, front against back (fringes), top layer against
   the hair under it, or random blobs.
2. **Strand statistics.** Every part's lengths are scaled (up to 80 cm), its
   strands leave the scalp at another angle (real roots leave at anything from
   nearly flat to nearly upright, the recipes at about one), and parts without
   curls may get loose spiral waves (phase shared by a clump).
   **Coverage.** Hair may cover only part of the template scalp (a real
   hairline, or a groom made on another head, leaves a band of it bare) and
   a share of roots may be missing at random (a sparse guide file), so that
   missing hair is not always the short hair of the balding recipes.
3. **Strays.** A fraction of strands bend away from their neighbours
   (flyaways), and every strand gets a slow lateral drift that makes it cross
   its neighbours.
4. **Deformation.** A smooth random displacement field over space (a uniform
   push such as wind or combing plus smooth noise), growing from the root to
   the tip, moves the whole groom; segment lengths are then restored
   (follow-the-leader) and the head pushes the strands out.

Every random choice is a function of (seed, root UV) or of the position in
space, so guide, dense and random-root sets of one mixed groom agree, as they
do for the recipes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from prior.head import TemplateHead
from prior.strands import NUM_POINTS, resample_polylines
from prior.synth.engine import Collider, Roots, Style, grow
from prior.synth.noise import hash_normal, hash_uniform, smooth_noise, uv_keys
from prior.synth.recipes import RECIPES, Recipe

MAX_LENGTH = 0.8  # longest centre-line a part's length scaling may ask for, m
LAYOUTS = ("parting", "front", "layers", "blobs")


@dataclass
class Mixed:
    """Several recipe styles across the scalp plus whole-groom variation.

    ``owner(roots) -> (R,) int`` says which of ``styles`` grows each root;
    ``seeds[k]`` is the seed ``styles[k]`` grows with. Amounts are metres.
    """

    styles: list[Style]
    seeds: list[int]
    owner: Callable[[Roots], np.ndarray]
    flyaways: float = 0.0  # fraction of strands that bend away
    cross: float = 0.0  # amplitude of each strand's lateral drift at the tip
    deform: float = 0.0  # displacement of the tips by the deformation field
    wind: float = 0.0  # 0 = smooth noise only .. 1 = a uniform push only
    bare: Callable[[Roots], np.ndarray] | None = None  # (R,) True where no hair grows
    seed: int = 0

    def bald(self, roots: Roots) -> np.ndarray:
        """``(R,)`` True where the part owning a root is bald there, or bare."""
        owner = self.owner(roots)
        out = np.zeros(len(roots), dtype=bool) if self.bare is None else self.bare(roots)
        for k, style in enumerate(self.styles):
            mine = owner == k
            if style.bald is not None and mine.any():
                out[mine] |= np.asarray(style.bald(roots.subset(mine)), dtype=bool)
        return out

    def grow(self, roots: Roots, head: TemplateHead) -> np.ndarray:
        """Strands ``(R, 100, 3)`` metres."""
        out = np.empty((len(roots), NUM_POINTS, 3))
        owner = self.owner(roots)
        for k, (style, seed) in enumerate(zip(self.styles, self.seeds, strict=True)):
            mine = owner == k
            if mine.any():
                out[mine] = grow(style, roots.subset(mine), head, seed)
        grown = out
        out = stray(out, uv_keys(roots.uv), self.seed, self.flyaways, self.cross)
        out = deform(out, self.seed, self.deform, self.wind)
        ramp = min(style.root_ramp for style in self.styles)
        return settle(out, head, reference=grown, ramp=ramp)


# --- the regions -------------------------------------------------------------


def region_owner(layout: str, parts: int, seed: int) -> Callable[[Roots], np.ndarray]:
    """A function ``Roots -> (R,) int`` in ``0 .. parts-1`` for a scalp layout.

    The regions are level sets of one smooth field (metres for the geometric
    layouts), with a boundary wobbling by about 1 cm.
    """
    rng = np.random.default_rng([seed, 401])
    angle = rng.uniform(0, np.pi)
    if layout == "blobs":
        cuts = np.sort(rng.uniform(-0.8, 0.8, parts - 1))
    else:
        first = rng.uniform(-0.04, 0.03)
        cuts = first + np.cumsum(rng.uniform(0.02, 0.06, parts - 1)) - 0.02

    def field(r: Roots) -> np.ndarray:
        p = r.positions
        if layout == "parting":  # a line at any angle over the top of the head
            f = p[:, 0] * np.cos(angle) + p[:, 2] * np.sin(angle)
        elif layout == "front":  # front of the scalp (a fringe) against the back
            f = p[:, 2] - 0.03
        elif layout == "layers":  # the top layer against the hair under it
            f = p[:, 1] - 0.08
        else:
            return smooth_noise(p, seed, 403, 0.09)
        return f + 0.01 * smooth_noise(p, seed, 405, 0.04)

    def owner(r: Roots) -> np.ndarray:
        return np.searchsorted(cuts, field(r)).astype(np.int64)

    return owner


def bare_scalp(coverage: float, dropout: float, seed: int) -> Callable[[Roots], np.ndarray]:
    """``Roots -> (R,)`` True where a groom leaves the scalp bare.

    About a ``coverage`` share of the template scalp is bare in one contiguous
    band (mostly low on the head: the nape, the sides, the temples), cut by a
    threshold fixed on the template's guide roots so that any root set gets the
    same band; ``dropout`` is the chance that any root is missing at random.
    """
    from prior.head import GUIDE_RES, template_head

    rng = np.random.default_rng([seed, 441])
    towards = rng.normal(size=3) * np.array([1.0, 0.5, 1.0]) + np.array([0.0, -0.8, 0.0])
    towards /= np.linalg.norm(towards)

    def field(p: np.ndarray) -> np.ndarray:
        return p @ towards / 0.04 + 0.8 * smooth_noise(p, seed, 443, 0.06)

    threshold = np.inf
    if coverage > 0:
        reference = template_head().scalp(GUIDE_RES).roots()[0].astype(np.float64)
        threshold = float(np.quantile(field(reference), 1.0 - min(coverage, 0.9)))

    def bare(r: Roots) -> np.ndarray:
        out = field(r.positions) > threshold
        if dropout > 0:
            out |= hash_uniform(uv_keys(r.uv), seed, 447)[:, 0] < dropout
        return out

    return bare


# --- strand statistics -------------------------------------------------------


def scaled_length(style: Style, scale: float) -> Style:
    """The style with its lengths times ``scale``, capped at :data:`MAX_LENGTH`."""
    base = style.length
    return dataclasses.replace(
        style, length=lambda r: np.minimum(np.asarray(base(r)) * scale, MAX_LENGTH)
    )


def with_lift(style: Style, offset: float, jitter: float) -> Style:
    """The style with its strands leaving the scalp ``offset`` more upright
    (``lift`` clipped to 0.02-0.95; a negative offset also lets roots leave
    flatter than the head push near the root allows by default) and a random
    root tilt of at least ``jitter`` rad."""
    lift = float(np.clip(style.lift + offset, 0.02, 0.95))
    ramp = style.root_ramp * float(np.clip(1.0 + 2.5 * offset, 0.15, 1.0))
    return dataclasses.replace(style, lift=lift, jitter=max(style.jitter, jitter), root_ramp=ramp)


def with_spiral(style: Style, radius: float, pitch: float, clump: float) -> Style:
    """Loose spiral waves (a helix of ``radius`` and ``pitch``, m) on a style
    without curls, their phase shared within clumps of UV spacing ``clump``."""
    if style.curl_radius > 0 or radius <= 0:
        return style
    return dataclasses.replace(
        style,
        curl_radius=radius,
        curl_pitch=pitch,
        curl_start=0.04,
        variation=max(style.variation, 0.25),
        clump_size=style.clump_size or clump,
        clump_strength=style.clump_strength or 0.25,
    )


# --- whole-groom passes ------------------------------------------------------


def _arc_fraction(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``(R, L)`` from the root and its fraction of the strand's length."""
    seg = np.linalg.norm(np.diff(points, axis=1), axis=-1)
    s = np.concatenate([np.zeros((len(points), 1)), np.cumsum(seg, axis=1)], axis=1)
    return s, s / np.maximum(s[:, -1:], 1e-9)


def _perpendicular(v: np.ndarray, to: np.ndarray) -> np.ndarray:
    out = v - (v * to).sum(-1, keepdims=True) * to
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-9)


def stray(
    points: np.ndarray, keys: np.ndarray, seed: int, flyaways: float, cross: float
) -> np.ndarray:
    """Flyaways and crossing strands on ``points (R, L, 3)``.

    A ``flyaways`` fraction of strands bends away from its neighbours (the tip
    moves by up to a third of the length, at most 8 cm); every strand drifts
    sideways by about
    ``cross`` metres at the tip along one or two slow oscillations.
    """
    if flyaways <= 0 and cross <= 0:
        return points
    s, frac = _arc_fraction(points)
    chord = points[:, -1] - points[:, 0]
    chord /= np.maximum(np.linalg.norm(chord, axis=-1, keepdims=True), 1e-9)
    u = hash_uniform(keys, seed, 411, 6)
    n = hash_normal(keys, seed, 413, 6)
    dir_a = _perpendicular(n[:, 0:3], chord)[:, None]
    dir_b = _perpendicular(n[:, 3:6], chord)[:, None]
    out = points.copy()
    if cross > 0:
        cycles = 0.3 + 1.2 * u[:, 1:2]
        phase = 2 * np.pi * u[:, 2:3]
        wobble = np.sin(2 * np.pi * cycles * frac + phase) - np.sin(phase)
        out += (cross * np.abs(n[:, 0:1]) * frac * wobble)[..., None] * dir_a
    if flyaways > 0:
        fly = u[:, 0:1] < flyaways
        bend = np.minimum(u[:, 3:4] * s[:, -1:] / 3, 0.08) * frac**2
        out += np.where(fly, bend, 0.0)[..., None] * dir_b
    return out


def deformation_field(points: np.ndarray, seed: int, wind: float) -> np.ndarray:
    """``(..., 3)`` unit-scale smooth random displacement at ``points (..., 3)``:
    a uniform push (weight ``wind``, mostly sideways and back) plus smooth
    noise of 15 cm wavelength."""
    rng = np.random.default_rng([seed, 421])
    push = rng.normal(size=3) * np.array([1.0, 0.4, 1.0])
    push /= np.linalg.norm(push)
    noise = np.stack([smooth_noise(points, seed, 423 + i, 0.15) for i in range(3)], axis=-1)
    return wind * push + (1.0 - wind) * noise


def deform(points: np.ndarray, seed: int, amount: float, wind: float) -> np.ndarray:
    """Move strands ``(R, L, 3)`` by ``amount`` times the deformation field at
    their centre-line, ramping in over the first 25 cm of arc (roots stay)."""
    if amount <= 0:
        return points
    s, _ = _arc_fraction(points)
    ramp = np.clip(s / 0.25, 0.0, 1.0) ** 1.5
    return points + amount * ramp[..., None] * deformation_field(points, seed, wind)


def settle(points: np.ndarray, head: TemplateHead, reference: np.ndarray | None = None,
           clearance: float = 0.002, ramp: float = 0.5) -> np.ndarray:  # fmt: skip
    """Restore the segment lengths of ``reference`` (default: the strands'
    own, so only the head push changes them) by follow-the-leader from the
    root, push the strands out of the head to ``clearance`` (``ramp`` times
    the arc length near the root), resample to 100 points by arc."""
    ref = points if reference is None else reference
    lengths = np.linalg.norm(np.diff(ref, axis=1), axis=-1)
    out = points.copy()
    for i in range(1, out.shape[1]):
        step = out[:, i] - out[:, i - 1]
        step /= np.maximum(np.linalg.norm(step, axis=-1, keepdims=True), 1e-12)
        out[:, i] = out[:, i - 1] + lengths[:, i - 1 : i] * step
    s, _ = _arc_fraction(out)
    need = np.minimum(clearance, ramp * s).reshape(-1)
    collider = Collider(head)
    flat = out.reshape(-1, 3)
    for _ in range(2):
        flat = collider.push(flat, need)
    out = flat.reshape(out.shape)
    out[:, 0] = points[:, 0]
    pts, _ = resample_polylines(out.reshape(-1, 3), np.full(len(out), out.shape[1]), NUM_POINTS)
    return pts


# --- the recipe --------------------------------------------------------------


# Recipes that shave or thin much of the scalp are drawn less often: mixed
# with others they mostly make patchy baldness that people rarely have.
SPARSE = ("mohawk", "undercut", "crown_bald", "receding", "buzz")


def _parts(seed: int, count: int) -> list[tuple[Recipe, int]]:
    """``count`` recipes (distinct) with the seed each one is sampled from."""
    rng = np.random.default_rng([seed, 431])
    names = sorted(RECIPES)
    weight = np.array([0.25 if n in SPARSE else 1.0 for n in names])
    names = rng.choice(names, size=count, replace=False, p=weight / weight.sum())
    return [(RECIPES[str(n)], int(rng.integers(0, 2**31))) for n in names]


def build_mixed(p: dict[str, float], seed: int) -> Mixed:
    """The :class:`Mixed` groom of parameters ``p`` (see :data:`MIXED`)."""
    count = int(np.clip(np.floor(p["parts"]), 1, 3))
    layout = LAYOUTS[int(np.clip(np.floor(p["layout"]), 0, len(LAYOUTS) - 1))]
    styles, seeds = [], []
    rng = np.random.default_rng([seed, 433])
    for rec, sub in _parts(seed, count):
        style = rec.style(rec.sample(sub), sub)
        scale = p["length_scale"] * float(np.exp(rng.normal(0.0, 0.15)))
        style = scaled_length(style, scale)
        style = with_lift(style, p["lift"] + float(rng.normal(0.0, 0.1)), 0.35)
        style = with_spiral(style, max(p["spiral"], 0.0), p["spiral_pitch"], 0.12)
        styles.append(style)
        seeds.append(sub)
    return Mixed(
        styles=styles,
        seeds=seeds,
        owner=region_owner(layout, count, seed),
        flyaways=max(p["flyaways"], 0.0),
        cross=p["cross"],
        deform=max(p["deform"], 0.0),
        wind=p["wind"],
        bare=bare_scalp(max(p["coverage"], 0.0), max(p["dropout"], 0.0), seed),
        seed=seed,
    )


MIXED = Recipe(
    "mixed",
    "1-3 recipes across the scalp, longer, spiral waves, strays, deformed",
    {
        "parts": (1.0, 3.999),  # floor: how many recipes share the scalp
        "layout": (0.0, 3.999),  # floor: index into LAYOUTS
        "length_scale": (0.7, 1.8),
        "spiral": (-0.004, 0.008),  # spiral wave radius (m) for parts without curls; <= 0: none
        "spiral_pitch": (0.04, 0.09),
        "flyaways": (-0.02, 0.05),  # fraction of strands; <= 0: none
        "cross": (0.0, 0.012),
        "deform": (-0.01, 0.06),  # tip displacement (m); <= 0: none
        "wind": (0.0, 1.0),
        "lift": (-0.3, 0.4),  # added to each part's lift (how upright roots leave the scalp)
        "coverage": (-0.4, 0.5),  # share of the template scalp left bare; <= 0: none
        "dropout": (-0.5, 0.6),  # chance a root is missing at random; <= 0: none
    },
    build_mixed,  # type: ignore[arg-type]  # a Mixed, not a Style: generate() grows both
)
