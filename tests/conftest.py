"""Shared fixtures. Derived assets (the template head) are cached per test
session in a temporary folder so the suite never depends on ~/.cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# Passive OpenMP waits, as `groomfit` itself sets them (apps/cli.py): spinning
# threads make torch ~10x slower while other processes share the cores.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# Under pytest-xdist (`-n N`) each worker gets its share of the cores, so N workers
# running torch side by side do not oversubscribe them (3x slower on 2 cores). Set
# here, before numpy and torch load (recon.executor loads neither; tests/test_workers.py).
from recon.executor import THREAD_VARIABLES, available_cores  # noqa: E402

if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    _share = max(1, available_cores() // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))
    for _variable in THREAD_VARIABLES:
        os.environ.setdefault(_variable, str(_share))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL_DEV = REPO.parent / "shared" / "data" / "real-dev"


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("groomfit-cache")
    old = os.environ.get("GROOMFIT_CACHE_DIR")
    os.environ["GROOMFIT_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        os.environ.pop("GROOMFIT_CACHE_DIR", None)
    else:
        os.environ["GROOMFIT_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def real_dev() -> Path:
    """``../shared/data/real-dev``; tests that need it skip when it is absent."""
    if not REAL_DEV.is_dir():
        pytest.skip("../shared/data/real-dev is not present")
    return REAL_DEV


@pytest.fixture(scope="session")
def head():
    from prior.head import template_head

    return template_head()


@pytest.fixture(scope="session")
def capture(tmp_path_factory) -> Path:
    """A 6-view 96² capture of a bob, in a random similarity frame (shared by the
    fit and command tests; nothing may write into it)."""
    from recon.render import random_similarity

    path = tiny_capture(tmp_path_factory.mktemp("capture"), "bob", 3, 1500, views=6,
                        frame=random_similarity(2))  # fmt: skip
    before = _listing(path)
    yield path
    assert _listing(path) == before, "a test wrote into the shared capture"


def _listing(folder: Path) -> dict[str, tuple[int, int]]:
    """``{relative path: (size, mtime_ns)}`` of every file under ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}  # fmt: skip


@pytest.fixture(scope="session")
def calibrate_scene(tmp_path_factory):
    """``(root, cameras)``: ``root/photos`` (12 PNGs of tests/recon/calibrate_scene.py's
    scene) and ``root/masks`` (the box), for the SfM and ``groomfit calibrate`` tests."""
    from tests.recon.calibrate_scene import build_scene

    root = tmp_path_factory.mktemp("calibrate-scene")
    return root, build_scene(root)


@pytest.fixture(scope="session")
def parting_penetration(head) -> dict[str, float]:
    """Per mille of strands inside the head after upsampling the held-out centre
    parting (the first test seed after the upsampler's validation seeds, as
    ``groomfit eval prior`` takes it) by method: nearest, bilinear, neural."""
    from prior.densify import upsample
    from prior.refine import penetration_permille
    from prior.synth import generate
    from prior.synth.dataset import TEST_SEED_BASE
    from prior.upsampler import VALIDATION_SEEDS

    g = generate("centre_part", TEST_SEED_BASE + VALIDATION_SEEDS, roots="guide", head=head)
    return {
        m: penetration_permille(
            upsample(g.strands, texels=g.texels, method=m, head=head), head, per="strand"
        )
        for m in ("nearest", "bilinear", "neural")
    }


def random_curves(rng: np.random.Generator, n: int = 20, ragged: bool = True, extras: bool = True):
    """Random wavy curves in metres, ragged vertex counts by default."""
    from prior.strands import Curves

    counts = rng.integers(2, 40, size=n) if ragged else np.full(n, 25)
    pts = []
    for c in counts:
        steps = rng.normal(0.0, 0.004, size=(c - 1, 3)) + np.array([0.0, -0.005, 0.001])
        root = rng.uniform(-0.08, 0.08, size=3)
        pts.append(np.concatenate([root[None], root + np.cumsum(steps, axis=0)]))
    kw = {}
    if extras:
        kw = dict(
            widths=rng.uniform(4e-5, 1e-4, size=int(counts.sum())),
            root_uv=rng.uniform(0, 1, size=(n, 2)),
            guide=rng.integers(0, 2, size=n).astype(bool),
        )
    return Curves(np.concatenate(pts), counts, **kw)


def tiny_capture(out: Path, category: str, seed: int, roots: int, *, views: int = 5,
                 render_seed: int = 0, frame=None) -> Path:  # fmt: skip
    """Render recipe groom ``(category, seed)`` with ``roots`` strands into a
    ``views`` x 96² capture folder ``out`` (optionally in a similarity ``frame``)."""
    from prior.synth import generate
    from recon.render import RenderConfig, render_capture

    groom = generate(category, seed, roots=roots).strands
    cfg = RenderConfig(views=views, size=96, supersample=1, seed=render_seed)
    render_capture(groom.to_curves(), out, cfg, frame=frame)
    return out


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m apps`` as a user would, capturing output."""
    return subprocess.run(
        [sys.executable, "-m", "apps", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ},
        timeout=600,
    )
