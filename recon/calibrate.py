"""Structure from motion on raw photos: a capture folder from uncalibrated images.

:func:`calibrate` runs COLMAP through pycolmap on the CPU -- SIFT feature
extraction, exhaustive (or sequential) matching with geometric verification,
incremental mapping -- and writes a capture folder :func:`recon.capture.load_capture`
reads::

    CAPTURE/
      images/            copies of the input photos, same names
      masks/             copies of the hair masks (only when masks_dir is given)
      sparse/0/          the largest model COLMAP found (cameras/images/points3D .bin)
      colmap/database.db COLMAP's features and matches (kept for debugging)
      colmap/models/<i>/ every model the mapper found (sparse/0 is one of them)

When SfM fails (or anything else stops it), calibrate removes what it wrote
-- the copied photos and masks, ``colmap/``, ``sparse/`` and the output folder
if it made it -- so a failed run leaves no half capture behind;
``keep_failed`` keeps them to look at COLMAP's database.

Known intrinsics are given in groomfit's convention (pixel centres at integer
coordinates, SPEC §2); they are converted to COLMAP's (centres at half-integers)
here, written into the database as the cameras' prior, and held fixed during
bundle adjustment:

* ``intrinsics=(fx, fy, cx, cy[, extra...])``: the whole camera is known.
  Focal lengths, principal point and the model's distortion parameters (the
  optional ``extra`` values in COLMAP's order; zero when left out) are all kept
  fixed (``ba_refine_focal_length``, ``ba_refine_principal_point``,
  ``ba_refine_extra_params``, and the absolute-pose ``abs_pose_refine_*``
  flags are all off). The camera model defaults to ``PINHOLE``.
* ``focal=f``: only the focal length (pixels) is known; it is fixed, the
  principal point sits at the image centre (COLMAP never refines it by
  default) and the model's distortion is still estimated.

The hair masks are not used for SfM (hair is a poor place for features); they
are only copied. The world frame of the result is COLMAP's arbitrary
similarity frame; the head alignment step (:mod:`recon.align`) finds the head
in it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from prior import GroomfitError
from recon.camera import MODEL_LAYOUT
from recon.capture.photos import list_images, list_masks, require_masks
from recon.distortion import SUPPORTED_MODELS

__all__ = ["CalibrationResult", "calibrate", "parse_intrinsics", "MATCHERS", "MIN_IMAGES"]

MATCHERS = ("exhaustive", "sequential")
MIN_IMAGES = 3
REGISTERED_WARN_FRACTION = 0.9
"""Warn when fewer than this fraction of the photos register."""

_MAX_EXTRACTION_THREADS = 4

_TRY = (
    "try photos with more overlap between neighbouring views (<= 20-30 degrees apart), more "
    "visible texture around the subject (a patterned backdrop or a newspaper on the table), "
    "or a different --max-image-size"
)


@dataclass
class CalibrationResult:
    """What :func:`calibrate` produced.

    Attributes:
        registered: image names (file names in ``images/``) that got a camera, sorted.
        unregistered: image names the mapper could not register, sorted.
        num_points: number of 3D points in the chosen model.
        mean_reprojection_px: mean reprojection error of those points (pixels).
        model_dir: the written model, ``CAPTURE/sparse/0``.
    """

    registered: list[str]
    unregistered: list[str]
    num_points: int
    mean_reprojection_px: float
    model_dir: Path


def parse_intrinsics(text: str) -> tuple[float, ...]:
    """``"fx,fy,cx,cy[,extra...]"`` (pixels, groomfit convention) as floats.

    Raises:
        GroomfitError: not 4 or more comma-separated finite numbers, or focal
            lengths that are not positive.
    """
    parts = [p.strip() for p in str(text).replace(" ", ",").split(",") if p.strip()]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise GroomfitError(
            f"--intrinsics {text!r}: expected numbers 'fx,fy,cx,cy' (pixels), e.g. "
            "'1500,1500,959.5,539.5'"
        ) from None
    _check_intrinsics(values, f"--intrinsics {text!r}")
    return values


def _check_intrinsics(values: Sequence[float], what: str) -> None:
    if len(values) < 4:
        raise GroomfitError(
            f"{what}: expected 4 values fx,fy,cx,cy (pixels, plus optional distortion "
            f"parameters), got {len(values)}"
        )
    if not all(np.isfinite(v) for v in values):
        raise GroomfitError(f"{what}: values must be finite numbers")
    if values[0] <= 0 or values[1] <= 0:
        raise GroomfitError(f"{what}: focal lengths fx, fy must be positive")


def _progress(enabled: bool, message: str) -> None:
    if enabled:
        print(f"calibrate: {message}", file=sys.stderr, flush=True)


def _list_photos(images_dir: Path) -> dict[str, Path]:
    """The photos by stem (:func:`recon.capture.photos.list_images`), at least
    :data:`MIN_IMAGES` of them."""
    if not images_dir.is_dir():
        raise GroomfitError(f"{images_dir}: images folder not found")
    photos = list_images(images_dir)
    if not photos:
        raise GroomfitError(f"{images_dir}: no .png, .jpg or .jpeg photos")
    if len(photos) < MIN_IMAGES:
        raise GroomfitError(
            f"{images_dir}: SfM needs at least {MIN_IMAGES} overlapping photos, found {len(photos)}"
        )
    return photos


def _image_size(path: Path) -> tuple[int, int]:
    """``(height, width)`` of a photo, or a GroomfitError naming it."""
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise GroomfitError(f"{path}: cannot read ({e.strerror})") from None
    img = None
    if buf.size:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None or img.ndim < 2 or min(img.shape[:2]) < 16:
        raise GroomfitError(f"{path}: not a readable image (or smaller than 16 pixels)")
    return int(img.shape[0]), int(img.shape[1])


def _check_masks(masks_dir: Path, photos: dict[str, Path]) -> list[Path]:
    """The mask files to copy, one per photo, paired as a capture pairs them
    (:func:`recon.capture.photos.list_masks`)."""
    if not masks_dir.is_dir():
        raise GroomfitError(f"{masks_dir}: masks folder not found")
    masks = list_masks(masks_dir, photos)
    require_masks(masks_dir, masks, photos, photos)
    return [masks[stem] for stem in photos]


def _prepare_output(out: Path, images_dir: Path, masks_dir: Path | None) -> tuple[bool, bool]:
    """Make ``out`` ready; returns (photos in place, masks in place).

    An earlier calibrate output (it has ``colmap/database.db``) is overwritten;
    otherwise existing ``images/``, ``masks/`` or ``sparse/`` are refused unless
    they are the inputs themselves (calibrating a capture folder in place).
    """
    images_in_place = images_dir.resolve() == (out / "images").resolve()
    masks_in_place = masks_dir is not None and masks_dir.resolve() == (out / "masks").resolve()
    if out.exists() and not out.is_dir():
        raise GroomfitError(f"{out}: exists and is not a folder")
    for given, name in ((images_dir, "images"), (masks_dir, "masks")):
        if given is not None and (out / name).resolve() in given.resolve().parents:
            raise GroomfitError(
                f"{given}: lies inside {out / name}, which calibrate rewrites; move it elsewhere"
            )
    earlier = (out / "colmap" / "database.db").is_file()
    keep = {"images": images_in_place, "masks": masks_in_place or masks_dir is None}
    for name in ("images", "masks", "sparse"):
        if (out / name).exists() and not keep.get(name) and not earlier:
            raise GroomfitError(
                f"{out}: already has {name}/ (not from groomfit calibrate); choose a new output "
                "folder or remove it"
            )
    out.mkdir(parents=True, exist_ok=True)
    for name in ("images", "masks", "sparse", "colmap"):
        if (out / name).exists() and not keep.get(name):
            shutil.rmtree(out / name)
    return images_in_place, masks_in_place


@contextlib.contextmanager
def _removed_on_failure(out: Path, written: list[str], made_out: bool, keep: bool):
    """On any exception in the block, remove ``out/<written>`` (and ``out`` when
    ``made_out`` and it is left empty) unless ``keep``; a
    :class:`GroomfitError` then says what happened to the files."""
    try:
        yield
    except BaseException as e:
        if not keep:
            for name in written:
                shutil.rmtree(out / name, ignore_errors=True)
            if made_out and out.is_dir() and not any(out.iterdir()):
                out.rmdir()
        if not isinstance(e, GroomfitError):
            raise
        what = (f"its files are kept in {out}" if keep else
                f"what it wrote to {out} is removed; --keep-failed keeps it")  # fmt: skip
        raise GroomfitError(f"{e} ({what})") from None


@contextlib.contextmanager
def _colmap_log(level: int):
    """Show only COLMAP log lines at or above ``level`` (0 info, 1 warning, 2 error,
    3 fatal only) meanwhile."""
    import pycolmap

    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = level
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _camera_params(model: str, size: tuple[int, int], intrinsics: Sequence[float]) -> list[float]:
    """COLMAP parameters (half-pixel principal point) of the known camera
    ``intrinsics`` for photos of ``size`` ``(height, width)``."""
    nf, ne = MODEL_LAYOUT[model]
    h, w = size
    fx, fy, cx, cy, *extra = (float(v) for v in intrinsics)
    if len(extra) not in (0, ne):
        raise GroomfitError(
            f"--intrinsics: camera model {model} takes {ne} distortion parameters after "
            f"fx,fy,cx,cy, got {len(extra)}"
        )
    if nf == 1 and abs(fx - fy) > 1e-6 * max(fx, fy):
        raise GroomfitError(
            f"--intrinsics: camera model {model} has one focal length but fx != fy; use "
            "--camera-model PINHOLE or OPENCV"
        )
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        raise GroomfitError(
            f"--intrinsics: principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} photos"
        )
    focal_values = [fx] if nf == 1 else [fx, fy]
    return [*focal_values, cx + 0.5, cy + 0.5, *(extra or [0.0] * ne)]


def _pin_cameras(
    database: Path, model: str, intrinsics: Sequence[float] | None, focal: float | None
) -> None:
    """Write the known intrinsics into the database cameras, marked as a prior."""
    import pycolmap

    nf, _ = MODEL_LAYOUT[model]
    db = pycolmap.Database.open(str(database))
    try:
        for cam in db.read_all_cameras():
            params = list(cam.params)
            if intrinsics is not None:
                params = _camera_params(model, (cam.height, cam.width), intrinsics)
            else:
                params[:nf] = [float(focal)] * nf
                params[nf : nf + 2] = [cam.width / 2, cam.height / 2]
            cam.params = params
            cam.has_prior_focal_length = True
            db.update_camera(cam)
    finally:
        db.close()


def _copy_files(files: Sequence[Path], folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for f in files:
        shutil.copy2(f, folder / f.name)


def _check_options(intrinsics, focal, camera_model, matcher, max_image_size):
    """The checked ``(intrinsics or None, camera model name)`` of :func:`calibrate`."""
    if intrinsics is not None and focal is not None:
        raise GroomfitError("give either the focal length or the full intrinsics, not both")
    if intrinsics is not None:
        intrinsics = tuple(float(v) for v in intrinsics)
        _check_intrinsics(intrinsics, "intrinsics")
    if focal is not None and not (np.isfinite(focal) and focal > 0):
        raise GroomfitError(f"--focal must be a positive number of pixels, got {focal}")
    if camera_model is None:
        camera_model = "PINHOLE" if intrinsics is not None else "SIMPLE_RADIAL"
    camera_model = str(camera_model).upper()
    if camera_model not in SUPPORTED_MODELS or camera_model not in MODEL_LAYOUT:
        raise GroomfitError(
            f"unknown camera model {camera_model!r}; choose one of {', '.join(SUPPORTED_MODELS)}"
        )
    if matcher not in MATCHERS:
        raise GroomfitError(f"unknown matcher {matcher!r}; choose {' or '.join(MATCHERS)}")
    if max_image_size is not None and max_image_size < 64:
        raise GroomfitError(f"--max-image-size must be at least 64 pixels, got {max_image_size}")
    return intrinsics, camera_model


def _photo_size(images_dir: Path, photos: list[Path], shared: bool, intrinsics) -> tuple[int, int]:
    """``(height, width)`` of the smallest photo size; photos of several sizes are
    refused when one camera (``shared``) or the intrinsics are shared."""
    sizes = {p.name: _image_size(p) for p in photos}
    distinct = sorted(set(sizes.values()))
    if len(distinct) > 1 and (shared or intrinsics is not None):
        examples = {}
        for name, s in sizes.items():
            examples.setdefault(s, name)
        shown = ", ".join(f"{examples[s]} is {s[1]}x{s[0]}" for s in distinct[:3])
        fix = "--per-image-camera" if intrinsics is None else "photos of one size"
        raise GroomfitError(
            f"{images_dir}: photos have different sizes ({shown}) but "
            f"{'one camera' if intrinsics is None else '--intrinsics'} is shared; use {fix}"
        )
    return distinct[0]


def _extract(
    database: Path,
    images: Path,
    names: list[str],
    camera_model: str,
    single_camera: bool,
    max_image_size: int | None,
    progress: bool,
) -> None:
    """SIFT features of the photos ``names`` in ``images``, into ``database``."""
    import pycolmap

    _progress(progress, f"extracting SIFT features from {len(names)} photos")
    reader = pycolmap.ImageReaderOptions(camera_model=camera_model)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    # SIFT on the CPU takes ~1-2 GB per thread at COLMAP's 3200 px default size
    extraction.num_threads = min(os.cpu_count() or 1, _MAX_EXTRACTION_THREADS)
    if max_image_size is not None:
        extraction.max_image_size = int(max_image_size)
    mode = pycolmap.CameraMode.SINGLE if single_camera else pycolmap.CameraMode.PER_IMAGE
    pycolmap.extract_features(
        str(database),
        str(images),
        image_names=names,
        camera_mode=mode,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )


def _match(database: Path, matcher: str, progress: bool) -> None:
    """Verified feature matches of every pair (``exhaustive``) or of neighbours
    in file-name order (``sequential``)."""
    import pycolmap

    _progress(progress, f"matching features ({matcher})")
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    match = pycolmap.match_exhaustive if matcher == "exhaustive" else pycolmap.match_sequential
    match(str(database), matching_options=matching, device=pycolmap.Device.cpu)


def _map(database: Path, images: Path, models_dir: Path, pinned: bool, fixed: bool, seed: int):
    """COLMAP's incremental mapping; ``pinned``: the focal length is known,
    ``fixed``: the whole camera is. Returns the models found ``{i: Reconstruction}``."""
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = seed
    options.mapper.random_seed = seed
    options.triangulation.random_seed = seed
    if pinned:
        options.ba_refine_focal_length = False
        options.mapper.abs_pose_refine_focal_length = False
    if fixed:
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        options.mapper.abs_pose_refine_extra_params = False
    models_dir.mkdir(parents=True, exist_ok=True)
    return pycolmap.incremental_mapping(str(database), str(images), str(models_dir), options)


def _summarise(images_dir: Path, out: Path, best, names, models, models_dir, progress, start):
    """The result of the chosen model ``best``, written to ``out/sparse/0``; warns
    when too few photos registered."""
    model_dir = out / "sparse" / "0"
    model_dir.mkdir(parents=True, exist_ok=True)
    best.write_binary(str(model_dir))

    registered = sorted(best.images[i].name for i in best.reg_image_ids())
    unregistered = sorted(set(names) - set(registered))
    num_points = int(best.num_points3D())
    error = float(best.compute_mean_reprojection_error()) if num_points else float("nan")
    if len(registered) < REGISTERED_WARN_FRACTION * len(names):
        shown = ", ".join(unregistered[:10]) + (" ..." if len(unregistered) > 10 else "")
        split = (
            f"; COLMAP found {len(models)} separate models, the smaller ones are in {models_dir}"
            if len(models) > 1
            else ""
        )
        warnings.warn(
            f"{images_dir}: only {len(registered)} of {len(names)} photos registered; these have "
            f"no camera and reconstruction skips them: {shown}{split} ({_TRY})",
            stacklevel=3,
        )
    _progress(
        progress,
        f"registered {len(registered)}/{len(names)} photos, {num_points} points, "
        f"mean reprojection error {error:.2f} px, {time.perf_counter() - start:.1f} s "
        f"-> {model_dir}",
    )
    return CalibrationResult(registered, unregistered, num_points, error, model_dir)


def calibrate(
    images_dir,
    out_dir,
    *,
    intrinsics: Sequence[float] | None = None,
    focal: float | None = None,
    camera_model: str | None = None,
    single_camera: bool = True,
    masks_dir=None,
    max_image_size: int | None = None,
    matcher: str = "exhaustive",
    progress: bool = True,
    seed: int = 0,
    keep_failed: bool = False,
) -> CalibrationResult:
    """Run SfM on the photos in ``images_dir`` and write a capture folder ``out_dir``.

    Args:
        images_dir: flat folder of ``.png``/``.jpg``/``.jpeg`` photos (>= 3).
        out_dir: the capture folder to write (layout in the module docstring). It
            may be absent, empty, an earlier calibrate output (overwritten), or
            the capture folder that holds ``images_dir`` as ``images/``.
        intrinsics: known camera ``(fx, fy, cx, cy[, extra...])`` in pixels of
            the full-size photos, pixel centres at integers; kept fixed.
        focal: known focal length in pixels (the rest is estimated); kept fixed.
            Not together with ``intrinsics``.
        camera_model: COLMAP model name; default ``SIMPLE_RADIAL`` (``PINHOLE``
            when ``intrinsics`` are given).
        single_camera: one camera shared by all photos (they must share a size);
            False gives each photo its own intrinsics.
        masks_dir: hair masks to copy into ``masks/`` (one per photo stem).
        max_image_size: downscale photos whose longer side is larger before
            feature extraction (keypoints and cameras stay in full-size pixels);
            COLMAP's default is 3200.
        matcher: ``"exhaustive"`` (every pair; right for tens of views) or
            ``"sequential"`` (neighbours in file-name order, for video frames).
        progress: print one line per stage (and COLMAP's warnings and errors) on
            stderr; False keeps COLMAP silent.
        seed: COLMAP's random seed (RANSAC, mapping), for repeatable runs.
        keep_failed: on failure keep what was written (module docstring);
            by default it is removed.

    Returns:
        a :class:`CalibrationResult`. Warns when fewer than 90 % of the photos
        register.

    Raises:
        GroomfitError: bad input, or SfM registered no photos.
    """
    import pycolmap

    start = time.perf_counter()
    images_dir = Path(images_dir)
    out = Path(out_dir)
    intrinsics, camera_model = _check_options(
        intrinsics, focal, camera_model, matcher, max_image_size
    )
    by_stem = _list_photos(images_dir)
    photos = list(by_stem.values())
    size = _photo_size(images_dir, photos, single_camera, intrinsics)
    if intrinsics is not None:
        _camera_params(camera_model, size, intrinsics)  # validate early
    masks = _check_masks(Path(masks_dir), by_stem) if masks_dir is not None else []

    made_out = not out.exists()
    images_in_place, masks_in_place = _prepare_output(
        out, images_dir, Path(masks_dir) if masks_dir is not None else None
    )
    written = ["colmap", "sparse"] + ["images"] * (not images_in_place)
    written += ["masks"] * (bool(masks) and not masks_in_place)
    with _removed_on_failure(out, written, made_out, keep_failed):
        if not images_in_place:
            _progress(progress, f"copying {len(photos)} photos to {out / 'images'}")
            _copy_files(photos, out / "images")
        if masks and not masks_in_place:
            _copy_files(masks, out / "masks")
        colmap_dir = out / "colmap"
        colmap_dir.mkdir(parents=True, exist_ok=True)
        database = colmap_dir / "database.db"
        names = [p.name for p in photos]

        pycolmap.set_random_seed(seed)
        pinned = intrinsics is not None or focal is not None
        with _colmap_log(1 if progress else 3):
            _extract(
                database,
                out / "images",
                names,
                camera_model,
                single_camera,
                max_image_size,
                progress,
            )
            if pinned:
                _pin_cameras(database, camera_model, intrinsics, focal)
            _match(database, matcher, progress)
            _progress(progress, "incremental mapping")
            models_dir = colmap_dir / "models"
            models = _map(
                database, out / "images", models_dir, pinned, intrinsics is not None, seed
            )

        best = None
        if models:
            best = max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
        if best is None or best.num_reg_images() == 0:
            raise GroomfitError(
                f"{images_dir}: SfM registered none of the {len(photos)} photos; {_TRY}"
            )
        result = _summarise(images_dir, out, best, names, models, models_dir, progress, start)
        if not (out / "masks").is_dir():
            _progress(
                progress,
                f"no masks/ in {out}: add hair masks there (or pass --masks) or run "
                "`groomfit reconstruct --auto-masks` for approximate automatic masks",
            )
        return result
