"""Make the bundled demo capture that ``groomfit demo`` reconstructs.

    python examples/make_demo_capture.py [-o examples/demo_capture] [--size 320] [--views 16]

The groom is **harolongo**, the long wavy groom of Digital Salon
(github.com/digital-salon/Digital-Salon, ``data/hair/harolongo.data``, made on
``data/meshes/Retopologised_Female_Head_01_mod.obj``), MIT licence,
Copyright (c) 2024 Digital Salon; the MIT licence allows redistributing
derived renders as long as the notice travels with them, so the generated
``README.md`` carries it. It is the only groom of ``../shared/data/real-dev``
dense enough to render like a photo (7,905 strands; the other one, Sintel, is
228 guide strands) and its wavy hair falls well below the shoulders, so the
silhouette is clear from every side.

What the script does (it needs ``../shared/data/real-dev``, or ``--real-dev``):

1. reads the groom and its head mesh the way the benchmark's ``harolongo``
   scene does (:func:`recon.bench.scene_groom`: the mesh scaled by
   :func:`recon.bench.mesh_scale`), registers it onto the template head with
   :func:`recon.bench.register_real_groom` and keeps at most ``max_strands``
   strands (seeded; harolongo has fewer, so all of them);
2. renders it with :func:`recon.render.render_capture` in the random
   similarity frame :func:`recon.render.random_similarity` (like ``groomfit
   render --random-frame``), so a reconstruction has to solve the head
   alignment from the sparse points, as with a real capture;
3. shrinks the result for git: photos become JPEG (the COLMAP model is
   rewritten with the ``.jpg`` names), masks are 1-bit PNGs, and ``gt/`` keeps
   only what evaluation needs (``groom.ply``, ``head_transform.json``,
   ``render.json``; the per-view orientation maps are dropped);
4. checks the folder: it loads through :func:`recon.capture.load_capture` and
   :func:`recon.align.align_head` recovers ``gt/head_transform.json`` from the
   sparse points (the error is printed and returned by :func:`verify`).

The same arguments give the same files, up to a few pixels of a few photos
(the renderer's float sums depend on torch's threading) and the JPEG encoder.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "demo_capture"
GROOM_FILE = "digital-salon/harolongo.data"  # relative to the real-dev folder
HEAD_FILE = "digital-salon/head.obj"
LICENSE_FILE = "digital-salon/LICENSE"
SOURCE = (
    "github.com/digital-salon/Digital-Salon: data/hair/harolongo.data on "
    "data/meshes/Retopologised_Female_Head_01_mod.obj"
)
OURS = ("images", "masks", "sparse", "gt", "README.md")


def subsample(curves, count: int | None, seed: int):
    """At most ``count`` strands of ``curves`` (seeded, in their original order)."""
    from prior.strands import Curves

    if count is None or len(curves) <= count:
        return curves
    keep = np.sort(np.random.default_rng(seed).choice(len(curves), size=count, replace=False))
    o = curves.offsets
    idx = np.concatenate([np.arange(o[i], o[i + 1]) for i in keep])
    return Curves(
        curves.points[idx],
        curves.counts[keep],
        widths=None if curves.widths is None else curves.widths[idx],
        root_uv=None if curves.root_uv is None else curves.root_uv[keep],
        guide=None if curves.guide is None else curves.guide[keep],
    )


def registered_groom(real_dev: Path, seed: int = 0):
    """harolongo on the template head (template frame, metres) and the
    ``(4, 4)`` template -> groom-file similarity of the registration."""
    from prior import GroomfitError
    from prior.formats import read_curves
    from prior.formats.mesh import read_mesh
    from recon.bench import mesh_scale, register_real_groom

    groom = read_curves(real_dev / GROOM_FILE)
    head = read_mesh(real_dev / HEAD_FILE)
    head.apply_scale(mesh_scale(groom, head))
    moved, matrix = register_real_groom(groom, head, seed)
    # both heads face +z: a registration that turns the face more than 45 degrees
    # away (align_head sometimes lands on the back-to-front solution) is wrong
    face = matrix[:3, :3] @ np.array([0.0, 0.0, 1.0])
    if face[2] < np.cos(np.radians(45)) * np.linalg.norm(face):
        raise GroomfitError(
            f"register_real_groom (seed {seed}) turned the head around; try another --seed"
        )
    return moved, matrix


def _prepare(out: Path) -> None:
    """Empty ``out`` of an earlier demo capture; refuse anything else."""
    from prior import GroomfitError

    if out.exists() and any(out.iterdir()) and not (out / "gt" / "render.json").is_file():
        raise GroomfitError(f"{out} is not an earlier demo capture; choose another output folder")
    for name in OURS:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    out.mkdir(parents=True, exist_ok=True)


def shrink(rendered: Path, cameras, out: Path, *, jpeg_quality: int = 90, gt_strands=None):
    """Copy the capture ``rendered`` into ``out`` in its compact form (module doc, step 3)."""
    import cv2
    import pycolmap

    from prior.formats import read_curves, write_curves
    from recon.camera import write_colmap

    (out / "images").mkdir()
    (out / "masks").mkdir()
    (out / "gt").mkdir()
    renamed = []
    for cam in cameras:
        stem = cam.stem
        image = cv2.imread(str(rendered / "images" / f"{stem}.png"), cv2.IMREAD_COLOR)
        cv2.imwrite(
            str(out / "images" / f"{stem}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
        )
        mask = cv2.imread(str(rendered / "masks" / f"{stem}.png"), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(
            str(out / "masks" / f"{stem}.png"),
            (mask > 127).astype(np.uint8) * 255,
            [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 9],
        )
        renamed.append(replace(cam, name=f"{stem}.jpg"))
    rec = pycolmap.Reconstruction(str(rendered / "sparse" / "0"))
    points = np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)
    write_colmap(renamed, out / "sparse" / "0", points=points)
    groom = subsample(read_curves(rendered / "gt" / "groom.ply"), gt_strands, seed=1)
    write_curves(out / "gt" / "groom.ply", groom, "m")
    shutil.copy2(rendered / "gt" / "head_transform.json", out / "gt" / "head_transform.json")
    return len(groom)


def verify(out: Path, views: int) -> dict:
    """Load ``out`` like a user's capture and solve its head alignment.

    Returns ``{"views", "points", "align_mean_mm", "align_max_mm"}``: the
    distance between the template head's vertices placed by the solved and
    by the true transform, in template-head millimetres.
    """
    from prior import GroomfitError
    from prior.head import template_head
    from recon.align import align_head
    from recon.capture import load_capture

    capture = load_capture(out)
    if len(capture) != views or capture.points is None or capture.head_transform is not None:
        raise GroomfitError(f"{out}: expected {views} views with sparse points")
    if not all(v.mask.any() for v in capture.views):
        raise GroomfitError(f"{out}: a mask is empty")
    truth = np.asarray(json.loads((out / "gt" / "head_transform.json").read_text())["matrix"])
    solved = align_head(points=capture.points, cameras=capture.cameras).matrix
    verts = np.asarray(template_head().mesh.vertices, dtype=np.float64)
    scale = float(np.cbrt(np.linalg.det(truth[:3, :3])))
    err = (
        np.linalg.norm(
            (verts @ solved[:3, :3].T + solved[:3, 3]) - (verts @ truth[:3, :3].T + truth[:3, 3]),
            axis=1,
        )
        / scale
    )
    return {
        "views": len(capture),
        "points": len(capture.points),
        "align_mean_mm": round(float(err.mean() * 1e3), 2),
        "align_max_mm": round(float(err.max() * 1e3), 2),
    }


README = """\
# Demo capture

A small synthetic multi-view capture that `groomfit demo` reconstructs: {views}
photos of {size}x{size} px of a real groom on groomfit's template head, hair
masks, a COLMAP model with sparse points, and the ground truth for scoring.
The capture sits in a random similarity frame (like an SfM reconstruction), so
the reconstruction solves the head alignment itself; `gt/` is never read by
the reconstruction.

## The groom and its licence

**harolongo**, the long wavy groom of Digital Salon ({source}),
registered onto groomfit's template head and rendered by groomfit. It was
made on another head, and a similarity cannot make the two heads agree
everywhere: some roots at the crown lie inside the template's cranium, so skin
shows through there. The groom is used under the MIT licence:

```
{license}```

## How it was made

```bash
python examples/make_demo_capture.py{args}
```

({strands:,} strands registered with `recon.bench.register_real_groom`,
rendered by `recon.render.render_capture` with `RenderConfig(views={views},
size={size}, seed={seed})` in the frame `random_similarity({seed})`; photos
re-encoded as JPEG quality {quality}, masks as 1-bit PNG, the per-view
ground-truth orientation maps dropped. `recon.align.align_head` on the sparse
points recovers `gt/head_transform.json` to {align_mean} mm on average over the
template head's vertices, {align_max} mm at most.)

## Layout

```
images/view_NNN.jpg        photos (8-bit sRGB JPEG)
masks/view_NNN.png         hair masks (1-bit PNG, white = hair)
sparse/0/                  COLMAP model: cameras, images (named *.jpg), {points:,} sparse points
gt/groom.ply               ground-truth groom, capture frame, metres: {gt_strands:,} strands
gt/head_transform.json     template head -> capture similarity ({{"matrix": 4x4}})
gt/render.json             the render settings
```
"""


def main(
    out: Path = DEFAULT_OUT,
    size: int = 320,
    views: int = 16,
    *,
    seed: int = 0,
    max_strands: int | None = 20_000,
    gt_strands: int | None = None,
    jpeg_quality: int = 90,
    real_dev: Path | None = None,
) -> Path:
    """Render, shrink and check the demo capture; returns the folder ``out``.

    Args:
        out: the capture folder (replaced if it holds an earlier demo capture).
        size: image width = height in pixels.
        views: number of views.
        seed: seeds the registration, the strand subsampling, the render
            (cameras, colours, noise) and the random frame.
        max_strands: at most this many strands are rendered.
        gt_strands: at most this many strands are kept in ``gt/groom.ply``
            (None: all that were rendered).
        jpeg_quality: JPEG quality of the photos.
        real_dev: the real-dev data folder (default ``../shared/data/real-dev``).
    """
    from prior import GroomfitError
    from recon.bench import real_dev_dir
    from recon.render import RenderConfig, random_similarity, render_capture

    real_dev = Path(real_dev) if real_dev is not None else real_dev_dir()
    if real_dev is None or not (real_dev / GROOM_FILE).is_file():
        raise GroomfitError(f"{GROOM_FILE} not found; pass --real-dev FOLDER")
    out = Path(out)
    start = time.perf_counter()
    groom, registration = registered_groom(real_dev, seed)
    groom = subsample(groom, max_strands, seed)
    cfg = RenderConfig(views=views, size=size, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        rendered = Path(tmp) / "capture"
        t0 = time.perf_counter()
        cameras = render_capture(groom, rendered, cfg, frame=random_similarity(seed), progress=True)
        render_s = time.perf_counter() - t0
        _prepare(out)
        kept = shrink(rendered, cameras, out, jpeg_quality=jpeg_quality, gt_strands=gt_strands)
        settings = json.loads((rendered / "gt" / "render.json").read_text())
    settings.update(
        groom=f"real-dev/{GROOM_FILE} (registered onto the template head)",
        registration=registration.tolist(),  # template -> groom-file frame, metres
        gt_strands=kept,
        frame=f"random_similarity({seed})",
        jpeg_quality=jpeg_quality,
    )
    (out / "gt" / "render.json").write_text(json.dumps(settings, indent=2) + "\n")
    check = verify(out, views)
    args = "" if out.resolve() == DEFAULT_OUT else f" -o {out}"
    args += "" if size == 320 else f" --size {size}"
    args += "" if views == 16 else f" --views {views}"
    args += "" if seed == 0 else f" --seed {seed}"
    (out / "README.md").write_text(
        README.format(
            views=views,
            size=size,
            seed=seed,
            source=SOURCE,
            license=(real_dev / LICENSE_FILE).read_text(),
            args=args,
            strands=len(groom),
            gt_strands=kept,
            points=check["points"],
            quality=jpeg_quality,
            align_mean=check["align_mean_mm"],
            align_max=check["align_max_mm"],
        )
    )
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(
        f"wrote {out}: {views} views of {size} px, {len(groom)} strands "
        f"(gt {kept}), {total / 2**20:.2f} MiB; render {render_s:.1f} s, "
        f"total {time.perf_counter() - start:.1f} s; head alignment error "
        f"{check['align_mean_mm']} mm mean, {check['align_max_mm']} mm max"
    )
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT, help="capture folder")
    ap.add_argument("--size", type=int, default=320, help="image size in pixels (default 320)")
    ap.add_argument("--views", type=int, default=16, help="number of views (default 16)")
    ap.add_argument("--seed", type=int, default=0, help="registration, render and frame seed")
    ap.add_argument("--real-dev", type=Path, help="real-dev data folder (default ../shared/...)")
    a = ap.parse_args()
    main(a.output, a.size, a.views, seed=a.seed, real_dev=a.real_dev)
