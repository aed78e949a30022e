"""Procedural synthetic grooms: the training-data generator for the prior.

``generate(category, seed, roots=...)`` grows a groom of one of the
:data:`CATEGORIES`: the :data:`RECIPES` (one clean hairstyle family each) and
``mixed`` (recipes combined across the scalp with real-hair variation,
:mod:`prior.synth.mixed`). The same (category, params, seed) always gives the
same strands, for any root set:

* ``"guide"`` -- one strand per non-bald texel of the 24 x 32 scalp map,
* ``"dense"`` -- one strand per non-bald texel of the 216 x 288 map,
* an int N -- N roots drawn uniformly in scalp UV (seeded) off the bald area.

Baldness map convention: ``baldness[r, c] = 1`` where a scalp texel grows no
hair, 0 where it does and 0 off the scalp (the fixed scalp mask of
:mod:`prior.head` says which texels are scalp at all).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from prior import GroomfitError
from prior.head import DENSE_RES, GUIDE_RES, TemplateHead, template_head
from prior.strands import Strands
from prior.synth.engine import Roots, Style, grow
from prior.synth.mixed import MIXED, Mixed
from prior.synth.recipes import RECIPES, Recipe

__all__ = ["CATEGORIES", "RECIPES", "SynthGroom", "generate", "recipe", "style_for"]

CATEGORIES: dict[str, Recipe] = {**RECIPES, MIXED.name: MIXED}


@dataclass
class SynthGroom:
    """A generated groom.

    Attributes:
        strands: ``(N, 100, 3)`` strands in metres with ``root_uv``.
        baldness: ``(24, 32)`` float32 baldness map (see module docstring).
        category, seed, params: what generated it.
        texels: ``(N, 2)`` int (row, col) of each strand's texel for grid root
            sets, else None.
    """

    strands: Strands
    baldness: np.ndarray
    category: str
    seed: int
    params: dict[str, float]
    texels: np.ndarray | None = None
    meta: dict = field(default_factory=dict)


def recipe(category: str) -> Recipe:
    if category not in CATEGORIES:
        raise GroomfitError(
            f"unknown category {category!r}; `groomfit synth --list` shows the {len(CATEGORIES)} categories"
        )
    return CATEGORIES[category]


def style_for(category: str, seed: int, params: dict[str, float] | None = None):
    """The full parameter dict (sampled from ``seed``, overridden by ``params``)
    and the :class:`Style` of a category (a :class:`Mixed` for ``mixed``)."""
    rec = recipe(category)
    full = rec.sample(seed)
    for k, v in (params or {}).items():
        if k not in rec.params:
            raise GroomfitError(
                f"category {category!r} has no parameter {k!r}; it has {', '.join(rec.params)}"
            )
        full[k] = float(v)
    return full, rec.style(full, seed)


def _grid_roots(head: TemplateHead, res) -> tuple[Roots, np.ndarray]:
    scalp = head.scalp(res)
    pos, nrm, uv = scalp.roots()
    return Roots(
        pos.astype(np.float64), nrm.astype(np.float64), uv.astype(np.float64)
    ), np.argwhere(scalp.mask)


def _bald(style: Style | Mixed, roots: Roots) -> np.ndarray:
    if style.bald is None:
        return np.zeros(len(roots), dtype=bool)
    return np.asarray(style.bald(roots), dtype=bool)


def _random_roots(head: TemplateHead, style: Style | Mixed, count: int, seed: int) -> Roots:
    rng = np.random.default_rng([seed, 211])
    found: list[Roots] = []
    have, tries = 0, 0
    while have < count:
        tries += 1
        if tries > 50:
            raise GroomfitError(f"cannot place {count} roots: the style is almost entirely bald")
        uv = rng.uniform(0.0, 1.0, size=(max(2 * (count - have), 64), 2))
        pos, nrm, on = head.scalp_points(uv)
        r = Roots(pos, nrm, uv).subset(on)
        r = r.subset(~_bald(style, r))
        found.append(r)
        have += len(r)
    cat = Roots(
        *(np.concatenate([getattr(f, k) for f in found]) for k in ("positions", "normals", "uv"))
    )
    return cat.subset(slice(0, count))


def generate(
    category: str,
    seed: int,
    roots: str | int = "guide",
    params: dict[str, float] | None = None,
    head: TemplateHead | None = None,
) -> SynthGroom:
    """Grow a synthetic groom.

    Args:
        category: a key of :data:`CATEGORIES`.
        seed: selects the parameters (unless given) and every random detail.
        roots: ``"guide"``, ``"dense"`` or a number of random roots.
        params: parameter overrides (names from ``CATEGORIES[category].params``).
        head: the template head (default: the shared one).
    """
    head = head or template_head()
    full, style = style_for(category, seed, params)
    groots, gtexels = _grid_roots(head, GUIDE_RES)
    gbald = _bald(style, groots)
    baldness = np.zeros(GUIDE_RES, dtype=np.float32)
    baldness[tuple(gtexels[gbald].T)] = 1.0
    texels = None
    if roots == "guide":
        r, texels = groots.subset(~gbald), gtexels[~gbald]
    elif roots == "dense":
        droots, dtexels = _grid_roots(head, DENSE_RES)
        keep = ~_bald(style, droots)
        r, texels = droots.subset(keep), dtexels[keep]
    elif isinstance(roots, (int, np.integer)) and not isinstance(roots, bool) and roots > 0:
        r = _random_roots(head, style, int(roots), seed)
    else:
        raise GroomfitError(f"roots must be 'guide', 'dense' or a positive number, not {roots!r}")
    pts = style.grow(r, head) if isinstance(style, Mixed) else grow(style, r, head, seed)
    strands = Strands(
        torch.from_numpy(pts.astype(np.float32)), torch.from_numpy(r.uv.astype(np.float32))
    )
    return SynthGroom(strands, baldness, category, int(seed), full, texels)
