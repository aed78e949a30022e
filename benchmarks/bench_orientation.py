"""Gabor orientation maps: speed on 16 views of 512^2, and accuracy per config.

    python benchmarks/bench_orientation.py [--out benchmarks/ORIENTATION.md] [--captures DIR ...]

Speed: ``orientation_maps`` on 16 synthetic-hair views of 512 x 512 with the
default config (32 orientations), in a fresh subprocess per torch thread count
so that the peak RSS is that of the maps alone (plus torch itself).

Accuracy: synthetic hair with a known flow field. Strands are streamlines of a
smooth orientation field theta(x, y), integrated (midpoint rule, 0.5 px steps)
from random seeds and drawn anti-aliased (cv2.polylines, LINE_AA) at 4x
resolution with random brightness and 0.5-1.5 px width, then area-downsampled.
Half the views are "clean" (noise sigma 0.02), half "noisy" (sigma 0.08, then a
Gaussian blur of 0.8 px). Outside an elliptical hair mask the image is a flat
background. The error is the undirected angle to theta(x, y) at mask pixels,
all of them and those with confidence >= the threshold. White-noise images
calibrate the confidence threshold. ``--captures`` also scores rendered
captures (``groomfit render`` / ``recon.render`` layout, with ``gt/orient``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from recon.orientation import (
    CONFIDENT,
    OrientationConfig,
    angular_error_deg,
    orientation_maps,
)

SIZE = 512
VIEWS = 16


def flow_field(x, y, p):
    """Strand angle (radians) of the synthetic flow at pixel ``(x, y)``."""
    return p[0] + p[1] * np.sin(x / p[2] + p[3]) + p[4] * np.cos(y / p[5] + p[6])


def synthetic_hair(size: int, seed: int, noisy: bool, strands: int = 3000, ss: int = 4):
    """``(image (H, W) float32, mask (H, W) bool, theta (H, W) float64)``."""
    rng = np.random.default_rng(seed)
    p = [rng.uniform(0, np.pi), rng.uniform(0.3, 0.8), rng.uniform(30, 80), rng.uniform(0, 6),
         rng.uniform(0.2, 0.6), rng.uniform(30, 80), rng.uniform(0, 6)]  # fmt: skip
    step, n_steps = 0.5, 300
    pts = rng.uniform(-20, size + 20, (strands, 2))
    length = rng.integers(60, n_steps, strands)
    trace = np.empty((n_steps + 1, strands, 2))
    trace[0] = pts
    d = None
    for s in range(n_steps):  # midpoint rule; keep the direction continuous (undirected field)
        a = flow_field(pts[:, 0], pts[:, 1], p)
        v = np.stack([np.cos(a), np.sin(a)], 1)
        if d is not None:
            v *= np.sign((v * d).sum(1, keepdims=True) + 1e-12)
        a2 = flow_field(*(pts + 0.5 * step * v).T, p)
        v2 = np.stack([np.cos(a2), np.sin(a2)], 1)
        v2 *= np.sign((v2 * v).sum(1, keepdims=True) + 1e-12)
        pts = pts + step * v2
        d = v2
        trace[s + 1] = pts
    canvas = np.full((size * ss, size * ss), 0.35, np.float32)
    value = np.clip(0.35 + rng.normal(0, 0.2, strands), 0, 1)
    width = rng.integers(2, 7, strands)  # at 4x: 0.5 - 1.5 px
    scale = ss * 16  # 4 fractional bits
    for i in range(strands):
        poly = np.round(trace[: length[i] + 1, i] * scale + (ss - 1) / 2 * 16).astype(np.int32)
        cv2.polylines(canvas, [poly[:, None]], False, float(value[i]), int(width[i]), cv2.LINE_AA, 4)  # fmt: skip
    img = cv2.resize(canvas, (size, size), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    mask = ((xx - size / 2) / (0.42 * size)) ** 2 + ((yy - size / 2) / (0.46 * size)) ** 2 < 1
    img = np.where(mask, img, 0.6).astype(np.float32)
    img = img + rng.normal(0, 0.08 if noisy else 0.02, img.shape).astype(np.float32)
    if noisy:
        img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return np.clip(img, 0, 1), mask, np.remainder(flow_field(xx, yy, p), np.pi)


def dataset(size: int = SIZE, views: int = VIEWS):
    data = [synthetic_hair(size, seed, noisy=seed % 2 == 1) for seed in range(views)]
    return tuple(np.stack([d[i] for d in data]) for i in range(3))


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(npz: Path, threads: int) -> dict:
    """The timed run, in its own process (see main)."""
    torch.set_num_threads(threads)
    data = np.load(npz)
    images, masks = data["images"], data["masks"]
    orientation_maps(images[:1], masks[:1])  # warm up (oneDNN primitives, allocator)
    before = _rss_mb()
    t, c = time.perf_counter(), time.process_time()
    orientation_maps(images, masks)
    return {"threads": threads, "seconds": time.perf_counter() - t,
            "cpu_seconds": time.process_time() - c, "rss_before_mb": before,
            "peak_rss_mb": _rss_mb(), "loadavg_1min": os.getloadavg()[0]}  # fmt: skip


def accuracy(images, masks, truth, config: OrientationConfig, threshold: float = CONFIDENT):
    t = time.perf_counter()
    theta, conf = orientation_maps(images, masks, config)
    seconds = time.perf_counter() - t
    row = {"seconds": seconds}
    for name, views in (("clean", slice(0, None, 2)), ("noisy", slice(1, None, 2))):
        m = masks[views]
        err = angular_error_deg(theta[views], truth[views])[m]
        c = conf[views][m]
        sel = c >= threshold
        row[name] = {"median_all": float(np.median(err)), "mean_all": float(err.mean()),
                     "coverage": float(sel.mean()), "median_conf": float(np.median(err[sel]))}  # fmt: skip
    return row, theta, conf


def main(out: Path | None, threads_list: list[int], captures: list[Path]) -> dict:
    t = time.perf_counter()
    images, masks, truth = dataset()
    print(f"data: {VIEWS} views of {SIZE}^2 in {time.perf_counter() - t:.1f} s", flush=True)

    speed = []
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "views.npz"
        np.savez(npz, images=images, masks=masks)
        for threads in threads_list:
            for policy in ("", "PASSIVE") if threads > 1 else ("",):
                env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
                if policy:
                    env["OMP_WAIT_POLICY"] = policy
                cmd = [sys.executable, __file__, "--worker", str(npz), "--threads", str(threads)]
                res = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
                speed.append({"omp_wait_policy": policy or "(unset)",
                              **json.loads(res.stdout.strip().splitlines()[-1])})  # fmt: skip
                print("speed", speed[-1], flush=True)

    torch.set_num_threads(min(threads_list))
    base = OrientationConfig()
    plain = replace(base, smoothing=0.0)
    variants = [
        ("default", base),
        ("smoothing 1 px", replace(base, smoothing=1.0)),
        ("smoothing 3 px", replace(base, smoothing=3.0)),
        ("16 orientations", replace(base, n_orient=16)),
        ("64 orientations", replace(base, n_orient=64)),
        ("180 orientations", replace(base, n_orient=180)),
        ("13 px kernel", replace(base, ksize=13)),
        ("1 iteration", replace(base, iterations=1)),
        ("even (Chai)", replace(base, response="even")),
        ("even, 2 iterations", replace(base, response="even", iterations=2)),
        ("plain argmax", plain),
        ("plain, no sub-bin", replace(plain, subbin=False)),
        ("plain, 1 iteration", replace(plain, iterations=1)),
        ("plain, 2 iterations", replace(plain, iterations=2)),
        ("plain, even (Chai)", replace(plain, response="even")),
        ("plain, even, 2 iterations", replace(plain, response="even", iterations=2)),
    ]
    rows, kept = [], {}
    for name, cfg in variants:
        row, theta, conf = accuracy(images, masks, truth, cfg)
        rows.append((name, cfg, row))
        print(name, json.dumps(row), flush=True)
        if name in ("default", "plain argmax"):
            kept[name] = (conf, angular_error_deg(theta, truth))

    # threshold sweep and bins on the noisy views
    noisy = slice(1, None, 2)
    m = masks[noisy]
    sweeps = {}
    for name, (conf, err) in kept.items():
        e, c = err[noisy][m], conf[noisy][m]
        sweep = []
        for q in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7):
            sel = c >= q
            sweep.append((q, sel.mean(), np.median(e[sel]), np.percentile(e[sel], 90)))
        bins = []
        for lo in np.arange(0.0, 1.0, 0.1):
            sel = (c >= lo) & (c < lo + 0.1)
            if sel.mean() > 1e-3:
                bins.append((lo, sel.mean(), np.median(e[sel])))
        sweeps[name] = (sweep, bins)
    # confidence of white noise (no structure)
    rng = np.random.default_rng(0)
    noise_rows = []
    for sigma, blur in ((0.02, 0.0), (0.08, 0.0), (0.08, 0.8)):
        im = (0.5 + rng.normal(0, sigma, (2, 256, 256))).astype(np.float32)
        if blur:
            im = np.stack([cv2.GaussianBlur(v, (0, 0), blur) for v in im])
        pct = []
        for cfg in (base, plain):
            _, cf = orientation_maps(im, None, cfg)
            pct += list(np.percentile(cf[:, 16:-16, 16:-16], [50, 90]))
        noise_rows.append((sigma, blur, *pct))

    capture_rows = []
    for cap in captures:
        capture_rows += evaluate_capture(cap, [("default", base), ("plain argmax", plain),
                                               ("smoothing 3 px", replace(base, smoothing=3.0)),
                                               ("1 iteration", replace(base, iterations=1))])  # fmt: skip

    if out:
        write_table(out, speed, rows, sweeps, noise_rows, capture_rows, threads_list)
    return {"speed": speed, "accuracy": [(n, r) for n, _, r in rows]}


def evaluate_capture(capture: Path, configs) -> list[dict]:
    """Error against a rendered capture's ``gt/orient`` (recon.render's layout), per config."""
    stems = sorted(p.stem for p in (capture / "images").glob("*.png"))
    images = np.stack([cv2.imread(str(capture / "images" / f"{s}.png"))[..., ::-1] for s in stems])
    masks = np.stack([cv2.imread(str(capture / "masks" / f"{s}.png"), 0) > 127 for s in stems])
    gt = np.stack([np.load(capture / "gt" / "orient" / f"{s}_orient.npy") for s in stems])
    valid = masks & np.isfinite(gt)
    settings = json.loads((capture / "gt" / "render.json").read_text())
    out = []
    for name, cfg in configs:
        theta, conf = orientation_maps(images, masks, cfg)
        err, c = angular_error_deg(theta, gt)[valid], conf[valid]
        row = {"capture": capture.name, "path": str(capture), "groom": Path(settings.get("groom") or "?").name,
               "views": len(stems), "size": images.shape[1], "config": name,
               "median_all": float(np.median(err))}  # fmt: skip
        for q in (0.3, CONFIDENT, 0.7):
            sel = c >= q
            row[f"cover_{q}"] = float(sel.mean())
            row[f"median_{q}"] = float(np.median(err[sel])) if sel.any() else float("nan")
        out.append(row)
        print("capture", json.dumps(row), flush=True)
    return out


def _choices(rows, capture_rows) -> str:
    r = {name: row for name, _, row in rows}
    by = {(c["capture"], c["config"]): c["median_all"] for c in capture_rows}
    names = dict.fromkeys(c["capture"] for c in capture_rows)
    wins = sum(by[n, "default"] < by[n, "plain argmax"] for n in names)
    on_captures = f", and on {wins} of the {len(names)} rendered captures below" if names else ""
    d, p = r["default"], r["plain argmax"]
    ev, it1, nsb = r["plain, even (Chai)"], r["plain, 1 iteration"], r["plain, no sub-bin"]
    return (
        "Why the defaults. Smoothing (2 px, doubled-angle, contrast-weighted, confidence times "
        "coherence) against the plain argmax: noisy-view mean error "
        f"{p['noisy']['mean_all']:.1f} -> {d['noisy']['mean_all']:.1f} degrees, median "
        f"{p['noisy']['median_all']:.2f} -> {d['noisy']['median_all']:.2f} (a few blurs, so "
        f"nearly free){on_captures}. Among plain argmax variants: the quadrature energy has "
        f"{ev['noisy']['median_all'] / p['noisy']['median_all']:.1f}x lower median error than "
        f"Chai's even kernel on the noisy views ({p['noisy']['median_all']:.2f} vs "
        f"{ev['noisy']['median_all']:.2f} degrees), even after two refinement passes of the "
        "latter; sub-bin refinement takes the clean-view median from "
        f"{nsb['clean']['median_all']:.2f} to {p['clean']['median_all']:.2f} degrees for "
        "nothing; 16 or 64+ orientations change little once sub-bin is on (32 is the SPEC "
        "default); one refinement pass lowers the mean error (noisy "
        f"{p['noisy']['mean_all']:.1f} -> {it1['noisy']['mean_all']:.1f} degrees) but not the "
        f"median ({p['noisy']['median_all']:.2f} -> {it1['noisy']['median_all']:.2f}), less than "
        "smoothing does, at the cost of a second filtering pass, so `iterations` defaults to 0."
    )


def write_table(out, speed, rows, sweeps, noise_rows, capture_rows, threads_list):
    cpu = platform.processor() or platform.machine()
    cmd = "python benchmarks/bench_orientation.py"
    if capture_rows:
        cmd += " --captures " + " ".join(dict.fromkeys(r["path"] for r in capture_rows))
    lines = [
        "# Orientation maps",
        "",
        f"`{cmd}` on {cpu}, {os.cpu_count()} cores (shared with other jobs: the 1-minute load",
        "average at the time of each run is in the table), torch "
        f"{torch.__version__}, opencv {cv2.__version__}.",
        "",
        f"## Speed: {VIEWS} views of {SIZE}x{SIZE}, default config",
        "",
        f"`orientation_maps(images (16, 512, 512) float32, masks)` with `{OrientationConfig()}`",
        "(batch_size 4, tile_pixels 16384), timed after a one-view warm-up, each thread count in",
        "a fresh process. Peak RSS is the whole process (torch itself is most of it).",
        "Goal: < 10 s.",
        "",
        "| torch threads | OMP_WAIT_POLICY | seconds | CPU seconds | peak RSS (MB) "
        "| RSS before (MB) | load avg |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in speed:
        lines.append(f"| {s['threads']} | {s['omp_wait_policy']} | {s['seconds']:.2f} | {s['cpu_seconds']:.2f} | "
                     f"{s['peak_rss_mb']:.0f} | {s['rss_before_mb']:.0f} | {s['loadavg_1min']:.1f} |")  # fmt: skip
    lines += [
        "",
        "With the cores busy with other jobs, two OpenMP threads that spin while they wait for",
        "each other at every parallel region lose most of their time slices: two threads are",
        "then several times slower than one. `OMP_WAIT_POLICY=PASSIVE` (set before torch is",
        "imported) makes waiting threads sleep instead and removes the penalty.",
        "",
        "## Accuracy on synthetic hair (16 views of 512x512, known flow field)",
        "",
        f"Median and mean undirected error (degrees) over all mask pixels, and coverage / median error of the "
        f"pixels with confidence >= {CONFIDENT} (`recon.orientation.CONFIDENT`). 8 clean views "
        "(noise 0.02), 8 noisy views (noise 0.08 + blur 0.8 px). Seconds: all 16 views, "
        f"{min(threads_list)} thread(s), same machine load caveat.",
        "",
        "| config | seconds | clean: median | clean: mean | clean: conf cover | clean: conf median "
        "| noisy: median | noisy: mean | noisy: conf cover | noisy: conf median |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, _, r in rows:
        c, n = r["clean"], r["noisy"]
        lines.append(
            f"| {name} | {r['seconds']:.1f} | {c['median_all']:.2f} | {c['mean_all']:.2f} | "
            f"{c['coverage'] * 100:.0f} % | {c['median_conf']:.2f} | {n['median_all']:.2f} | "
            f"{n['mean_all']:.2f} | {n['coverage'] * 100:.0f} % | {n['median_conf']:.2f} |"
        )
    lines += [
        "",
        "Config fields that differ from the default, per row: "
        + "; ".join(
            f"{name}: "
            + (
                ", ".join(
                    f"{k}={v}"
                    for k, v in asdict(cfg).items()
                    if getattr(OrientationConfig(), k) != v
                )
                or "-"
            )  # fmt: skip
            for name, cfg, _ in rows
        )
        + ".",
        "",
        _choices(rows, capture_rows),
        "",
        "## Confidence threshold (noisy synthetic views)",
        "",
        "| threshold | default: coverage | default: median | default: 90th pct "
        "| plain argmax: coverage | plain: median | plain: 90th pct |",
        "|---|---|---|---|---|---|---|",
    ]
    (sw_d, bins_d), (sw_p, bins_p) = sweeps["default"], sweeps["plain argmax"]
    for (q, cov, med, p90), (_, cov2, med2, p902) in zip(sw_d, sw_p, strict=True):
        lines.append(f"| {q:.1f} | {cov * 100:.0f} % | {med:.2f} | {p90:.1f} | "
                     f"{cov2 * 100:.0f} % | {med2:.2f} | {p902:.1f} |")  # fmt: skip
    for name, bins in (("default", bins_d), ("plain argmax", bins_p)):
        lines += ["", f"Error per confidence bin, {name}:", "",
                  "| confidence | share of mask | median error |", "|---|---|---|"]  # fmt: skip
        for lo, share, med in bins:
            lines.append(f"| [{lo:.1f}, {lo + 0.1:.1f}) | {share * 100:.1f} % | {med:.2f} |")
    lines += [
        "",
        "Confidence of white noise (no structure; 2 views of 256x256, borders excluded):",
        "",
        "| noise sigma | blur (px) | default: median | default: 90th pct "
        "| plain: median | plain: 90th pct |",
        "|---|---|---|---|---|---|",
    ]
    for sigma, blur, a50, a90, b50, b90 in noise_rows:
        lines.append(f"| {sigma} | {blur} | {a50:.2f} | {a90:.2f} | {b50:.2f} | {b90:.2f} |")
    if capture_rows:
        lines += [
            "",
            "## Rendered captures",
            "",
            "Captures made by `recon.render.render_capture` from synthetic and real grooms (the",
            "render settings are in each capture's `gt/render.json`; any `groomfit render` output",
            "can be passed with `--captures`). `gt/orient` is the projected tangent of the",
            "front-most visible strand (NaN where none). All views of each capture;",
            "error against the ground truth at mask pixels where it is defined, for all of them",
            "and for those with confidence >= 0.3 / 0.5 / 0.7 (coverage, median).",
            "",
            "| capture | groom | views | size | config | all: median | >= 0.3 | >= 0.5 | >= 0.7 |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in capture_rows:
            cells = [f"{r[f'cover_{q}'] * 100:.0f} % / {r[f'median_{q}']:.1f}" for q in (0.3, CONFIDENT, 0.7)]  # fmt: skip
            lines.append(f"| {r['capture']} | {r['groom']} | {r['views']} | {r['size']} | "
                         f"{r['config']} | {r['median_all']:.1f} | " + " | ".join(cells) + " |")  # fmt: skip
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "ORIENTATION.md")
    ap.add_argument("--threads", default="1,2", help="torch thread counts for the speed runs")
    ap.add_argument("--captures", type=Path, nargs="*", default=[],
                    help="rendered captures (recon.render layout, with gt/orient) to score too")  # fmt: skip
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        print(json.dumps(worker(a.worker, int(a.threads))))
    else:
        main(a.out, [int(t) for t in a.threads.split(",")], a.captures)
