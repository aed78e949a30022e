"""Does the reconstruction survive a few wrong views, and what do the view weights do?

    python benchmarks/view_robustness.py [--scene bob] [--bad 3 11]
        [--corruptions none masks cameras] [--work DIR] [-o TABLE.md]

Builds the bench scene (as `groomfit bench` does), then copies of it with the
views ``--bad`` corrupted:

* ``masks``: each bad view gets the hair mask of the view 4 places on (a
  quarter turn around the head away): a segmentation that failed;
* ``cameras``: each bad view's camera is turned by 2 degrees about a random
  axis through its centre (seeded): a calibration that slipped.

and reconstructs every copy with the default pipeline under both view
weightings (``--view-weights agreement``, the default, and ``loss``) and in
``--mode hairstyle``, scored like the bench (F1 at 3 mm / 30 deg of a
300K-point sample against the truth resampled to 100 points per strand).
Prints a markdown table (and writes it with ``-o``), with the mask
agreement of the bad views and the median of the others.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

RUNS = (("full", "agreement"), ("full", "loss"), ("hairstyle", "agreement"))


def corrupt(scene_dir: Path, out: Path, kind: str, bad: list[int], seed: int = 0) -> Path:
    """A copy of the capture ``scene_dir`` at ``out`` with the views ``bad``
    (indices in the capture's order) corrupted by ``kind``."""
    import cv2

    from recon.camera import Camera, write_colmap
    from recon.capture import load_capture

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for sub in ("images", "gt"):
        (out / sub).symlink_to((scene_dir / sub).resolve())
    shutil.copytree(scene_dir / "masks", out / "masks")
    shutil.copytree(scene_dir / "sparse", out / "sparse")
    if kind == "none":
        return out
    capture = load_capture(scene_dir)
    stems = [v.stem for v in capture.views]
    if kind == "masks":
        for i in bad:
            src = next((scene_dir / "masks").glob(f"{stems[(i + 4) % len(stems)]}.*"))
            dst = next((out / "masks").glob(f"{stems[i]}.*"))
            cv2.imwrite(str(dst), cv2.imread(str(src), cv2.IMREAD_UNCHANGED))
        return out
    if kind != "cameras":
        raise SystemExit(f"unknown corruption {kind!r}")
    rng = np.random.default_rng(seed)
    cams = list(capture.cameras)
    for i in bad:
        axis = rng.normal(size=3)
        turn = cv2.Rodrigues(np.radians(2.0) * axis / np.linalg.norm(axis))[0]
        c = cams[i]
        centre = -np.asarray(c.R).T @ np.asarray(c.t)
        rot = turn @ np.asarray(c.R)
        cams[i] = Camera(c.name, c.K, rot, -rot @ centre, c.height, c.width, c.model, c.dist)
    shutil.rmtree(out / "sparse")
    write_colmap(cams, out / "sparse" / "0", points=capture.points)
    return out


def run(capture: Path, work: Path, mode: str, weights: str) -> dict:
    """Reconstruct ``capture`` into ``work`` and score it against its truth."""
    from prior.formats import read_curves
    from recon.bench.run import strands_100
    from recon.config import preset_config
    from recon.fit import reconstruct
    from recon.metrics.points import scores

    cfg = preset_config("fast", mode=mode, view_weights=weights, report=False)
    result = reconstruct(capture, work, cfg, overwrite=True, progress=False)
    truth = strands_100(read_curves(capture / "gt" / "groom.ply"))  # as the bench scores
    s = scores(read_curves(result.paths["groom_data"]), truth, max_points=300_000)
    return {"f1": s["f1_3mm_30deg"], "precision": s["precision_3mm_30deg"],
            "recall": s["recall_3mm_30deg"], "chamfer_mm": s["chamfer_mm"],
            "agreement": (result.metrics.get("geometry") or {}).get("view_agreement"),
            "weights": result.metrics["final_terms"]["view_weights"]}  # fmt: skip


def main(scene: str = "bob", bad: tuple[int, ...] = (3, 11),
         corruptions: tuple[str, ...] = ("masks", "cameras"), work: Path | None = None,
         out: Path | None = None) -> list[dict]:  # fmt: skip
    """The table's rows (also printed, and written to ``out`` when given)."""
    from recon import bench

    work = Path(work or Path.home() / ".cache" / "groomfit" / "view-robustness")
    root = Path.home() / ".cache" / "groomfit" / "bench-scenes"
    spec = next((s for s in bench.SCENES if s.name == scene), None)
    if spec is None:
        raise SystemExit(
            f"unknown scene {scene!r}: one of {', '.join(s.name for s in bench.SCENES)}"
        )
    scene_dir = bench.build_scene(spec, root)
    rows = []
    for kind in corruptions:
        capture = corrupt(scene_dir, work / f"{scene}-{kind}", kind, list(bad))
        for mode, weights in RUNS:
            r = run(capture, work / f"{scene}-{kind}-{mode}-{weights}", mode, weights)
            rows.append({"scene": scene, "corruption": kind, "mode": mode, "view_weights": weights,
                         **r})  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    lines = [
        f"Views {', '.join(map(str, bad))} of 16 corrupted; F1 etc. at 3 mm / 30 deg.",
        "",
        "| scene | corruption | mode | view weights | F1 | precision | recall | Chamfer mm "
        "| agreement bad / others | weight bad / others |",
        "|---|---|---|---|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        a, w = np.asarray(r["agreement"] or [np.nan]), np.asarray(r["weights"])
        rest = [i for i in range(len(w)) if i not in bad]
        agree = f"{np.mean(a[list(bad)]):.2f} / {np.median(a[rest]):.2f}" if len(a) > 1 else "-"
        lines.append(
            f"| {r['scene']} | {r['corruption']} | {r['mode']} | {r['view_weights']} | "
            f"{r['f1']:.3f} | {r['precision']:.3f} | {r['recall']:.3f} | {r['chamfer_mm']:.2f} | "
            f"{agree} | {np.mean(w[list(bad)]):.2f} / {np.median(w[rest]):.2f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        Path(out).write_text(text)
    return rows


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="bob")
    p.add_argument("--bad", type=int, nargs="+", default=[3, 11])
    p.add_argument("--corruptions", nargs="+", default=["masks", "cameras"],
                   choices=["none", "masks", "cameras"])  # fmt: skip
    p.add_argument("--work", type=Path, default=None)
    p.add_argument("-o", "--out", type=Path, default=None)
    a = p.parse_args()
    main(a.scene, tuple(a.bad), tuple(a.corruptions), a.work, a.out)
