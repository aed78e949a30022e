"""The synthetic training set: generation and the on-disk format.

Layout of a dataset folder::

    manifest.json            format, version, categories, seeds per split, shapes
    train/<category>.npz     one file per split and category
    test/<category>.npz

Splits are by seed: the training grooms of a category use seeds
``0 .. per_category - 1``; the held-out test grooms use seeds
``TEST_SEED_BASE + i``. Benchmarks draw scenes from ``BENCH_SEED_BASE + i``,
outside both. Training runs pick their checkpoints on a validation split
carved from train (:func:`split_validation`: every 20th training seed), so
the test split stays unseen until ``groomfit eval prior``. A category may
have its own counts (``counts``; the ``mixed`` category has many more grooms
than a recipe, since it spans far more arrangements).

Each ``.npz`` holds G grooms of one category (T = the 320 scalp texels of
the 24 x 32 guide map, in row-major order, as ``prior.head`` gives them):

=================  =====================  ======================================
key                shape, dtype           meaning
=================  =====================  ======================================
seeds              (G,) int64             the grooms' seeds
param_names        (P,) str               recipe parameter names
params             (G, P) float32         the sampled parameter values
texels             (T, 2) int16           (row, col) of each scalp texel
present            (G, T) bool            False where the texel is bald
displacements      (G, T, 99, 3) float16  strand point differences, metres
baldness           (G, 24, 32) uint8      baldness maps (1 = bald scalp)
extra_uv           (G, E, 2) float32      optional: random root UVs
extra_roots        (G, E, 3) float32      their root positions
extra_displacements (G, E, 99, 3) float16 their strands
=================  =====================  ======================================

A strand is ``root + cumsum(displacements)`` (summed in float32) with the
root of its texel (or of its UV) on the template head: :func:`load_split`
does that. Displacements are quantised to float16 with error feedback (each
one corrects the rounding of those before it), so rebuilt points stay within
a few micrometres of the original at half the size of float32.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.head import GUIDE_RES, template_head
from prior.synth import CATEGORIES, generate

FORMAT = "groomfit-synth-dataset"
VERSION = 1
TEST_SEED_BASE = 1_000_000
BENCH_SEED_BASE = 2_000_000
VALIDATION_EVERY = 20  # every 20th training seed is the validation split


def split_seeds(split: str, count: int) -> list[int]:
    """Seeds of the first ``count`` grooms of a split (``train``, ``test``, ``bench``)."""
    base = {"train": 0, "test": TEST_SEED_BASE, "bench": BENCH_SEED_BASE}
    if split not in base:
        raise ValueError(f"unknown split {split!r}")
    return [base[split] + i for i in range(count)]


def quantise_displacements(points: np.ndarray) -> np.ndarray:
    """float16 displacements ``(..., L-1, 3)`` of strands ``(..., L, 3)`` whose
    float32 cumulative sum tracks the points without accumulating rounding."""
    p = np.asarray(points, dtype=np.float64)
    out = np.empty(p.shape[:-2] + (p.shape[-2] - 1, 3), dtype=np.float16)
    rebuilt = p[..., 0, :].astype(np.float32)
    for i in range(p.shape[-2] - 1):
        q = (p[..., i + 1, :] - rebuilt).astype(np.float16)
        out[..., i, :] = q
        rebuilt = rebuilt + q.astype(np.float32)
    return out


def rebuild_strands(roots: np.ndarray, displacements: np.ndarray) -> np.ndarray:
    """Strands ``(..., L, 3)`` float32 from roots ``(..., 3)`` and displacements."""
    d = displacements.astype(np.float32)
    r = np.asarray(roots, dtype=np.float32)[..., None, :]
    return np.concatenate(
        [np.broadcast_to(r, d.shape[:-2] + (1, 3)), r + np.cumsum(d, axis=-2)], axis=-2
    )


def groom_arrays(args) -> dict[str, np.ndarray]:
    """The stored arrays of one groom; ``args = (category, seed, extra_roots)``."""
    category, seed, extra = args
    head = template_head()
    scalp = head.scalp(GUIDE_RES)
    texels = np.argwhere(scalp.mask)
    g = generate(category, seed, roots="guide", head=head)
    index = {tuple(t): i for i, t in enumerate(texels)}
    rows = np.array([index[tuple(t)] for t in g.texels], dtype=np.int64)
    disp = np.zeros((len(texels), 99, 3), dtype=np.float16)
    present = np.zeros(len(texels), dtype=bool)
    # strands are rebuilt from the texel roots, so quantise against those
    pts = g.strands.points.numpy().astype(np.float64)
    pts[:, 0] = scalp.positions[g.texels[:, 0], g.texels[:, 1]]
    disp[rows] = quantise_displacements(pts)
    present[rows] = True
    out = {
        "params": np.array([g.params[k] for k in CATEGORIES[category].params], dtype=np.float32),
        "present": present,
        "displacements": disp,
        "baldness": g.baldness.astype(np.uint8),
    }
    if extra:
        e = generate(category, seed, roots=extra, head=head)
        out["extra_uv"] = e.strands.root_uv.numpy().astype(np.float32)
        out["extra_roots"] = e.strands.points[:, 0].numpy().astype(np.float32)
        out["extra_displacements"] = quantise_displacements(e.strands.points.numpy())
    return out


def build_dataset(
    out_dir: str | os.PathLike,
    per_category: int = 100,
    test_per_category: int = 10,
    extra_roots: int = 0,
    categories: list[str] | None = None,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
    counts: dict[str, tuple[int, int]] | None = None,
) -> dict:
    """Generate the dataset into ``out_dir``; returns the manifest.

    ``counts`` maps a category to its own (train, test) counts instead of
    (``per_category``, ``test_per_category``). Files are written one category
    at a time (atomically), so an interrupted run keeps what it finished;
    re-running skips categories whose file exists.
    """
    out = Path(out_dir)
    categories = list(CATEGORIES if categories is None else categories)
    counts = dict(counts or {})
    for c in [*categories, *counts]:
        if c not in CATEGORIES:
            raise GroomfitError(f"unknown category {c!r}")
    for c in counts:
        if c not in categories:
            categories.append(c)
    per = {c: counts.get(c, (per_category, test_per_category)) for c in categories}
    texels = np.argwhere(template_head().scalp(GUIDE_RES).mask).astype(np.int16)
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "categories": categories,
        "splits": {"train": per_category, "test": test_per_category},
        "counts": {c: {"train": tr, "test": te} for c, (tr, te) in per.items()},
        "seed_bases": {"train": 0, "test": TEST_SEED_BASE},
        "texels": len(texels),
        "extra_roots": extra_roots,
        "guide_resolution": list(GUIDE_RES),
    }
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        for k, split in enumerate(("train", "test")):
            (out / split).mkdir(parents=True, exist_ok=True)
            for c in categories:
                count = per[c][k]
                path = out / split / f"{c}.npz"
                if path.exists() or count == 0:
                    if progress:
                        progress(count)
                    continue
                seeds = split_seeds(split, count)
                jobs = [(c, s, extra_roots) for s in seeds]
                results = list(pool.map(groom_arrays, jobs) if pool else map(groom_arrays, jobs))
                arrays = {k: np.stack([r[k] for r in results]) for k in results[0]}
                arrays["seeds"] = np.array(seeds, dtype=np.int64)
                arrays["param_names"] = np.array(list(CATEGORIES[c].params))
                arrays["texels"] = texels
                tmp = path.with_suffix(".tmp.npz")
                np.savez(tmp, **arrays)
                os.replace(tmp, path)
                if progress:
                    progress(count)
    finally:
        if pool:
            pool.shutdown()
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


@dataclass
class SplitData:
    """Grooms of one split: ``strands (G, T, 100, 3)`` float32 metres (zeros
    where ``present`` is False), ``present (G, T)``, ``baldness (G, 24, 32)``,
    ``category (G,)`` names, ``seeds (G,)`` and the scalp ``texels (T, 2)``."""

    strands: np.ndarray
    present: np.ndarray
    baldness: np.ndarray
    category: np.ndarray
    seeds: np.ndarray
    texels: np.ndarray


def subset_split(d: SplitData, keep: np.ndarray) -> SplitData:
    """The grooms of ``d`` where ``keep (G,)`` is True (or at the indices ``keep``)."""
    return SplitData(d.strands[keep], d.present[keep], d.baldness[keep], d.category[keep],
                     d.seeds[keep], d.texels)  # fmt: skip


def split_validation(d: SplitData, every: int = VALIDATION_EVERY) -> tuple[SplitData, SplitData]:
    """(train, validation) of a training split: the grooms whose seed is
    ``every - 1`` modulo ``every`` (1 in 20 by default) are the validation
    grooms, in every category. A split with no such seed (a small one) gives
    the last groom of each category that has two or more; one with a single
    groom per category validates on its training grooms."""
    val = d.seeds % every == every - 1
    if not val.any():
        last = np.r_[d.category[1:] != d.category[:-1], True]
        first = np.r_[True, d.category[1:] != d.category[:-1]]
        val = last & ~first
        if not val.any():
            return d, d
    return subset_split(d, ~val), subset_split(d, val)


def selection_split(folder: str | os.PathLike, select_on: str = "validation"):
    """(training grooms, grooms that pick the checkpoint) of a dataset folder:
    train minus validation and validation (:func:`split_validation`), or with
    ``select_on="test"`` all of train and the test split."""
    if select_on == "validation":
        return split_validation(load_split(folder, "train"))
    if select_on == "test":
        return load_split(folder, "train"), load_split(folder, "test")
    raise GroomfitError(f"select_on must be 'validation' or 'test', not {select_on!r}")


def read_manifest(folder: str | os.PathLike) -> dict:
    path = Path(folder) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise GroomfitError(
            f"{folder}: not a groomfit dataset (no manifest.json); make one with `groomfit dataset`"
        ) from None
    except json.JSONDecodeError as e:
        raise GroomfitError(f"{path}: broken manifest ({e.msg})") from None
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise GroomfitError(f"{path}: not a version-{VERSION} {FORMAT}")
    return manifest


def load_split(folder: str | os.PathLike, split: str = "train") -> SplitData:
    """Load one split of a dataset folder with strands rebuilt from their roots."""
    manifest = read_manifest(folder)
    scalp = template_head().scalp(GUIDE_RES)
    parts = []
    counts = manifest.get("counts", {})
    for c in manifest["categories"]:
        if counts.get(c, {}).get(split, 1) == 0:
            continue  # this category has no grooms in the split
        path = Path(folder) / split / f"{c}.npz"
        if not path.exists():
            raise GroomfitError(f"{path}: missing; re-run `groomfit dataset` to finish the dataset")
        with np.load(path) as z:
            texels = z["texels"].astype(np.int64)
            roots = scalp.positions[texels[:, 0], texels[:, 1]]
            strands = rebuild_strands(roots[None], z["displacements"])
            present = z["present"]
            strands[~present] = 0.0
            parts.append(
                (strands, present, z["baldness"], np.full(len(z["seeds"]), c), z["seeds"], texels)
            )
    if not parts:
        raise GroomfitError(f"{folder}: the {split} split has no grooms")
    return SplitData(
        strands=np.concatenate([p[0] for p in parts]),
        present=np.concatenate([p[1] for p in parts]),
        baldness=np.concatenate([p[2] for p in parts]),
        category=np.concatenate([p[3] for p in parts]),
        seeds=np.concatenate([p[4] for p in parts]),
        texels=parts[0][5],
    )
