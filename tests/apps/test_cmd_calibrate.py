"""``groomfit calibrate``: photos to a capture through SfM with free intrinsics
and unregistrable photos, and every bad input in one line (exit code 2)."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pycolmap
import pytest

from recon.capture import load_capture
from tests.apps.conftest import cli
from tests.conftest import run_cli
from tests.recon.calibrate_scene import SIZE, SQUARE, VIEWS, write_photos


def test_cli_end_to_end_with_unregistrable_photos(calibrate_scene, tmp_path):
    """Free intrinsics (SIMPLE_RADIAL), --max-image-size, two blank photos among the
    12: 12/14 < 90 % register, so a warning lists the blank ones; rc 0, JSON."""
    root, cameras = calibrate_scene
    photos, masks = tmp_path / "photos", tmp_path / "masks"
    photos.mkdir()
    masks.mkdir()
    for cam in cameras:
        (photos / cam.name).write_bytes((root / "photos" / cam.name).read_bytes())
        (masks / cam.name).write_bytes((root / "masks" / cam.name).read_bytes())
    for name in ("blank_a.png", "blank_b.png"):
        cv2.imwrite(str(photos / name), np.full((SIZE, SIZE, 3), 128, np.uint8))
        cv2.imwrite(str(masks / name), np.full((SIZE, SIZE), 255, np.uint8))
    out = tmp_path / "capture"
    start = time.perf_counter()
    proc = run_cli(
        "calibrate", str(photos), "-o", str(out), "--masks", str(masks),
        "--max-image-size", "320", "--json",
    )  # fmt: skip
    wall = time.perf_counter() - start
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert set(summary) >= {
        "registered", "unregistered", "num_points", "mean_reprojection_px", "seconds"
    }  # fmt: skip
    assert summary["unregistered"][-2:] == ["blank_a.png", "blank_b.png"]
    assert len(set(summary["registered"]) & {c.name for c in cameras}) >= 0.9 * VIEWS
    assert summary["num_points"] > 300 and 0 < summary["mean_reprojection_px"] < 1.0
    assert summary["seconds"] < wall  # the command's own time, within the process's
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("groomfit calibrate: warning: ")
    assert "only 12 of 14 photos registered" in lines[0]
    assert "blank_a.png, blank_b.png" in lines[0]
    assert sorted(p.name for p in (out / "images").iterdir()) == sorted(
        p.name for p in photos.iterdir()
    )
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "SIMPLE_RADIAL" and (cam.width, cam.height) == (SIZE, SIZE)
    np.testing.assert_allclose(cam.params[0], cameras[0].K[0, 0], rtol=0.03)  # focal estimated
    with pytest.warns(UserWarning, match="2 photo"):  # the blank ones have no camera
        capture = load_capture(out)
    assert len(capture.views) == len(summary["registered"])


def _cli_error(capfd, *args) -> str:
    rc = cli("calibrate", *args)
    out, err = capfd.readouterr()
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("groomfit calibrate: error: ")
    return lines[0]


@pytest.mark.parametrize(
    ("setup", "extra", "message"),
    [
        (lambda d: d / "nope", [], "images folder not found"),
        (lambda d: write_photos(d / "empty", []), [], "no .png, .jpg or .jpeg photos"),
        (lambda d: write_photos(d / "two", SQUARE[:2]), [], "at least 3"),
        (lambda d: write_photos(d / "bad", SQUARE, garbage="p9.png"), [], "p9.png: not a readable"),
        (
            lambda d: write_photos(d / "sizes", [(64, 64), (64, 80), (64, 64)]),
            [],
            "different sizes",
        ),
        (
            lambda d: write_photos(d / "i", SQUARE),
            ["--intrinsics", "50,50,x,31"],
            "expected numbers",
        ),
        (
            lambda d: write_photos(d / "i", SQUARE),
            ["--intrinsics", "50,50,31"],
            "expected 4 values",
        ),
        (lambda d: write_photos(d / "i", SQUARE), ["--intrinsics=-5,5,31,31"], "must be positive"),
        (lambda d: write_photos(d / "i", SQUARE), ["--intrinsics", "50,50,99,31"], "outside"),
        (
            lambda d: write_photos(d / "i", SQUARE),
            ["--intrinsics", "50,60,31,31", "--camera-model", "SIMPLE_RADIAL"],
            "has one focal length",
        ),
        (
            lambda d: write_photos(d / "i", SQUARE),
            ["--intrinsics", "50,50,31,31", "--focal", "50"],
            "not both",
        ),
        (
            lambda d: write_photos(d / "i", SQUARE),
            ["--camera-model", "NOPE"],
            "unknown camera model",
        ),
        (lambda d: write_photos(d / "i", SQUARE), ["--matcher", "vocab"], "unknown matcher"),
        (lambda d: write_photos(d / "i", SQUARE), ["--max-image-size", "10"], "at least 64"),
        (lambda d: write_photos(d / "i", SQUARE), ["--focal", "-3"], "positive number"),
        (
            lambda d: write_photos(d / "i", SQUARE),
            ["--masks", "{tmp}/nomasks"],
            "masks folder not found",
        ),
        (
            lambda d: (
                write_photos(d / "i", SQUARE) and write_photos(d / "m", SQUARE[:2]) and d / "i"
            ),
            ["--masks", "{tmp}/m"],
            "'p2': no mask m/p2.png for i/p2.png",
        ),
        (
            lambda d: (
                write_photos(d / "i", SQUARE)
                and write_photos(d / "m", [*SQUARE, (64, 64)])
                and d / "i"
            ),
            ["--masks", "{tmp}/m"],
            "'p3': mask m/p3.png has no photo",
        ),
        (
            lambda d: write_photos(d / "i", SQUARE, garbage="p0.jpg"),
            [],
            "'p0': two photos share the stem: i/p0.jpg and i/p0.png",
        ),
        (
            lambda d: (
                write_photos(d / "i", SQUARE)
                and write_photos(d / "out" / "images", SQUARE)
                and d / "i"
            ),
            [],
            "already has images/",
        ),
        # featureless photos: COLMAP runs and registers nothing
        (lambda d: write_photos(d / "blank", SQUARE), ["--json"], "SfM registered none of the 3"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capfd, setup, extra, message):
    images = setup(tmp_path)
    extra = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    line = _cli_error(capfd, images, "-o", tmp_path / "out", *extra)
    assert message in line, line


def test_sfm_failure_without_json_ends_with_the_error(tmp_path, capfd):
    """Progress lines (and COLMAP's warnings) come first; the error is one last line."""
    images = write_photos(tmp_path / "blank", SQUARE)
    rc = cli("calibrate", images, "-o", tmp_path / "out")
    _, err = capfd.readouterr()
    assert rc == 2
    lines = err.strip().splitlines()
    assert lines[0].startswith("calibrate: ")
    assert lines[-1].startswith("groomfit calibrate: error: ")
    assert "more overlap" in lines[-1] and "--max-image-size" in lines[-1]
    assert sum(line.startswith("groomfit calibrate: error") for line in lines) == 1


def test_native_writes_to_stdout_go_to_stderr_while_calibrating():
    """What a native library writes to file descriptor 1 (OpenBLAS's race warnings
    inside pycolmap) must not break --json: it goes to stderr inside the block."""
    import subprocess
    import sys

    code = ("import os\nfrom apps.output import native_output_to_stderr\n"
            "with native_output_to_stderr():\n    os.write(1, b'BLAS : native\\n')\n"
            "print('{}')")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout == "{}\n" and "BLAS : native" in proc.stderr
