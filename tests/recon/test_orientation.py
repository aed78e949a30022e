"""Gabor orientation maps: convention, accuracy on analytic images, the OpenCV
reference, masking, file round trip and input validation."""

import cv2
import numpy as np
import pytest
import torch

from prior import GroomfitError
from recon.orientation import (
    CONFIDENT,
    OrientationConfig,
    angular_error_deg,
    bank_angles,
    filter_responses,
    gabor_bank,
    load_orientation,
    orientation_maps,
    orientation_preview,
    reference_orientation,
    reference_responses,
    save_orientation,
)

S = 96  # image size of the analytic tests
INNER = (slice(12, -12), slice(12, -12))  # away from the reflected borders


def _grid(size: int = S):
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    return x, y


def stripes(theta: float, period: float, phase: float = 0.0, size: int = S) -> np.ndarray:
    """Sinusoidal stripes whose crests run at strand angle ``theta`` (image coords)."""
    x, y = _grid(size)
    across = -x * np.sin(theta) + y * np.cos(theta)  # distance across the stripes
    return 0.5 + 0.4 * np.cos(2 * np.pi * across / period + phase)


def gaussian_lines(theta: float, spacing: float, width: float = 0.8, offset: float = 0.0):
    """Anti-aliased (Gaussian profile) parallel bright lines at strand angle ``theta``."""
    x, y = _grid()
    d = (-x * np.sin(theta) + y * np.cos(theta) + offset) / spacing
    d = (d - np.round(d)) * spacing
    return 0.2 + 0.6 * np.exp(-(d**2) / (2 * width**2))


def _median_err(theta, truth, region=INNER) -> float:
    return float(np.nanmedian(angular_error_deg(theta[(...,) + region], truth[(...,) + region])))


# ----------------------------------------------------------------------------- convention


def _line_image(p0, p1, size: int = 64):
    img = np.zeros((size, size), np.uint8)
    cv2.line(img, p0, p1, 255, 1, cv2.LINE_AA)
    mask = cv2.dilate((img > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return img, mask


@pytest.mark.parametrize(
    ("p0", "p1", "expected"),
    [
        ((0, 32), (63, 32), 0.0),  # horizontal
        ((32, 0), (32, 63), np.pi / 2),  # vertical
        ((0, 0), (63, 63), np.pi / 4),  # (0, 0) -> (10, 10): down-right in the image
        ((0, 63), (63, 0), 3 * np.pi / 4),  # up-right
    ],
)
def test_convention_single_lines(p0, p1, expected):
    img, mask = _line_image(p0, p1)
    theta, conf = orientation_maps(img[None], mask[None])
    inner = np.zeros_like(mask)
    inner[12:-12, 12:-12] = True
    err = angular_error_deg(theta[0][mask & inner], expected)
    assert np.median(err) < 1.0
    assert np.median(conf[0][mask & inner]) > CONFIDENT


def test_bank_is_opencv_kernels_with_theta_shifted_by_90_degrees():
    config = OrientationConfig(n_orient=8)
    even, odd = (k.double().numpy()[:, 0] for k in gabor_bank(config, dtype=torch.float64))
    k = config.kernel_size
    assert even.shape == (8, k, k) == odd.shape
    for i, angle in enumerate(bank_angles(8)):
        args = ((k, k), config.sigma, angle + np.pi / 2, config.wavelength, config.gamma)
        cv_even = cv2.getGaborKernel(*args, 0.0, cv2.CV_64F)
        cv_odd = cv2.getGaborKernel(*args, np.pi / 2, cv2.CV_64F)
        cv_even = cv_even - cv_even.mean()
        for ours, ref in ((even[i], cv_even), (odd[i], cv_odd)):
            scale = (ours * ref).sum() / (ref * ref).sum()
            assert scale > 0
            np.testing.assert_allclose(ours, scale * ref, atol=1e-12)
        assert abs(even[i].sum()) < 1e-12  # zero DC


def test_unit_contrast_stripes_respond_with_one():
    config = OrientationConfig(n_orient=4)  # bin 0 = horizontal strands
    img = 0.5 + 0.5 * np.cos(2 * np.pi * _grid()[1] / config.wavelength)
    resp = filter_responses(torch.from_numpy(img)[None, None].float(), config)[0]
    np.testing.assert_allclose(resp[0][INNER].numpy(), 0.5, rtol=2e-3)
    assert resp[2][INNER].max() < 0.05  # vertical filter: nearly nothing


# ----------------------------------------------------------------------------- accuracy


def test_stripes_at_many_angles_and_periods():
    rng = np.random.default_rng(0)
    angles = rng.uniform(0, np.pi, 24)
    periods = rng.uniform(4.0, 6.0, 24)
    images = np.stack(
        [
            stripes(a, p, rng.uniform(0, 2 * np.pi), size=64)
            for a, p in zip(angles, periods, strict=True)
        ]
    )
    theta, conf = orientation_maps(images.astype(np.float32))
    truth = np.broadcast_to(angles[:, None, None], theta.shape)
    err = angular_error_deg(theta[(...,) + INNER], truth[(...,) + INNER])
    assert np.median(err) < 0.2  # far below the 5.6 degree bin
    assert np.percentile(err, 99) < 2.0
    assert np.median(conf[(...,) + INNER]) > 0.9
    # without the sub-bin refinement the error is the bin quantisation
    theta_q, _ = orientation_maps(images.astype(np.float32), None, OrientationConfig(subbin=False))
    err_q = angular_error_deg(theta_q[(...,) + INNER], truth[(...,) + INNER])
    assert 0.8 < np.median(err_q) < 2.0
    np.testing.assert_array_less(err_q, 180 / 32 / 2 + 0.2)


def test_antialiased_lines_at_many_angles():
    rng = np.random.default_rng(1)
    angles = rng.uniform(0, np.pi, 24)
    images = np.stack([gaussian_lines(a, 5.0, 0.8, rng.uniform(0, 5)) for a in angles])
    theta, _ = orientation_maps(images)
    truth = np.broadcast_to(angles[:, None, None], theta.shape)
    assert _median_err(theta, truth) < 0.5
    assert np.percentile(angular_error_deg(theta, truth)[(...,) + INNER], 95) < 2.0


def test_curved_lines_follow_the_analytic_tangent():
    x, y = _grid()
    # concentric rings around an off-image centre: tangent is perpendicular to the radius
    cx, cy = -30.0, 20.0
    r = np.hypot(x - cx, y - cy)
    rings = 0.5 + 0.4 * np.cos(2 * np.pi * r / 5.0)
    rings_truth = np.remainder(np.arctan2(y - cy, x - cx) + np.pi / 2, np.pi)
    # wavy parallel lines y = A sin(2 pi x / L) + k P
    a, length, period = 6.0, 80.0, 5.0
    waves = 0.5 + 0.4 * np.cos(2 * np.pi * (y - a * np.sin(2 * np.pi * x / length)) / period)
    waves_truth = np.remainder(np.arctan(a * 2 * np.pi / length * np.cos(2 * np.pi * x / length)), np.pi)  # fmt: skip
    theta, conf = orientation_maps(np.stack([rings, waves]).astype(np.float32))
    assert _median_err(theta[0], rings_truth) < 1.0
    assert _median_err(theta[1], waves_truth) < 2.0
    assert np.median(conf[:, 12:-12, 12:-12]) > 0.8


def test_confidence_is_contrast_invariant_and_low_without_structure():
    rng = np.random.default_rng(2)
    strong = stripes(0.7, 5.0)
    weak = 0.5 + 0.25 * (strong - 0.5)
    flat = np.full((S, S), 0.5)
    noise = 0.5 + rng.normal(0.0, 0.005, (S, S))
    _, conf = orientation_maps(np.stack([strong, weak, flat, noise]).astype(np.float32))
    c = np.median(conf[(...,) + INNER].reshape(4, -1), axis=1)
    assert c[0] > 0.9
    assert abs(c[0] - c[1]) < 0.05  # a quarter of the contrast, about the same confidence
    assert c[2] < 1e-3  # no texture at all
    assert c[3] < CONFIDENT  # faint noise: below the recommended threshold
    # pixel by pixel too, not only in the median
    assert np.abs(conf[0] - conf[1])[INNER].max() < 0.05


def test_smoothing_reduces_the_error_on_noisy_curves():
    rng = np.random.default_rng(7)
    x, y = _grid()
    cx, cy = -30.0, 20.0
    rings = 0.5 + 0.2 * np.cos(2 * np.pi * np.hypot(x - cx, y - cy) / 5.0)
    truth = np.remainder(np.arctan2(y - cy, x - cx) + np.pi / 2, np.pi)
    noisy = (rings + rng.normal(0, 0.15, rings.shape)).astype(np.float32)[None]
    mask = np.zeros((1, S, S), bool)
    mask[:, 8:-8, 8:-8] = True
    raw, conf_raw = orientation_maps(noisy, mask, OrientationConfig(smoothing=0.0))
    smooth, conf = orientation_maps(noisy, mask, OrientationConfig(smoothing=2.0))
    err_raw, err = (angular_error_deg(t[0], truth)[INNER] for t in (raw, smooth))
    assert np.mean(err) < 0.6 * np.mean(err_raw)
    assert np.median(err) < np.median(err_raw)
    assert np.isnan(smooth[0][~mask[0]]).all() and (conf[0][~mask[0]] == 0).all()
    assert (conf <= conf_raw + 1e-6).all()  # coherence <= 1 only lowers the confidence


# ----------------------------------------------------------------------------- reference


def _test_image(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x, y = _grid(72)
    theta = 0.4 + 0.8 * np.sin(x / 25.0) * np.cos(y / 30.0)
    img = 0.5 + 0.3 * np.cos(2 * np.pi * (-x * np.sin(theta) + y * np.cos(theta)) / 4.5)
    return (img + rng.normal(0, 0.05, img.shape)).astype(np.float32)


@pytest.mark.parametrize(
    "config", [OrientationConfig(), OrientationConfig(response="even", n_orient=12)]
)
def test_torch_responses_match_opencv(config):
    img = _test_image()
    ours = filter_responses(torch.from_numpy(img)[None, None], config)[0].double().numpy()
    ref = reference_responses(img, config)
    assert ours.shape == ref.shape == (config.n_orient, *img.shape)
    np.testing.assert_allclose(ours, ref, atol=2e-5 * ref.max())
    k_ours, k_ref = ours.argmax(0), ref.argmax(0)
    differ = k_ours != k_ref
    # (the first and last rows and columns mirror onto themselves, so theta and
    # pi - theta respond identically there: exact ties)
    assert differ[1:-1, 1:-1].mean() < 1e-3
    # where the argmax differs, the two bins tie to float32 precision
    i, j = np.nonzero(differ)
    gap = ref[k_ref[i, j], i, j] - ref[k_ours[i, j], i, j]
    assert np.all(gap <= 1e-5 * ref.max())


@pytest.mark.parametrize(
    "config",
    [OrientationConfig(), OrientationConfig(iterations=1), OrientationConfig(smoothing=0.0)],
)
def test_orientation_maps_match_reference(config):
    img = _test_image(4)
    mask = np.zeros(img.shape, bool)
    mask[5:60, 10:70] = True
    theta, conf = orientation_maps(img[None], mask[None], config)
    ref_theta, ref_conf = reference_orientation(img, mask, config)
    np.testing.assert_array_equal(np.isnan(theta[0]), ~mask)
    np.testing.assert_array_equal(np.isnan(ref_theta), ~mask)
    err = angular_error_deg(theta[0], ref_theta)[mask]
    assert np.mean(err < 0.01) > 0.998
    np.testing.assert_allclose(conf[0], ref_conf, atol=1e-4)


def test_batching_tiling_and_input_types_do_not_change_the_result():
    rng = np.random.default_rng(5)
    gray = np.stack([_test_image(seed)[:40, :50] for seed in (10, 11, 12)])
    tint = np.array([1.0, 0.8, 0.6])
    rgb = np.clip(gray[..., None] * tint * 255 + rng.normal(0, 3, (3, 40, 50, 3)), 0, 255)
    rgb = rgb.astype(np.uint8)
    masks = rng.random((3, 40, 50)) > 0.3
    theta, conf = orientation_maps(rgb, masks, OrientationConfig(iterations=1))
    for kw in ({"batch_size": 1}, {"batch_size": 2, "tile_pixels": 333}):
        t2, c2 = orientation_maps(rgb, masks, OrientationConfig(iterations=1), **kw)
        np.testing.assert_allclose(
            np.nan_to_num(t2, nan=-1), np.nan_to_num(theta, nan=-1), atol=1e-5
        )
        np.testing.assert_allclose(c2, conf, atol=1e-6)
    # luma of RGB == explicit gray; uint16 == uint8 * 257; torch in -> torch out
    # (unsmoothed: smoothing spreads each rare argmax flip over its neighbours)
    plain = OrientationConfig(smoothing=0.0)
    gray = (rgb.astype(np.float32) / 255) @ np.array([0.299, 0.587, 0.114], np.float32)
    tg, _ = orientation_maps(gray, masks, plain)
    t16, _ = orientation_maps(rgb.astype(np.uint16) * 257, masks, plain)
    tt, ct = orientation_maps(torch.from_numpy(rgb), torch.from_numpy(masks), plain)
    t0, _ = orientation_maps(rgb, masks, plain)
    assert isinstance(tt, torch.Tensor) and tt.dtype == torch.float32 and tt.shape == (3, 40, 50)
    assert isinstance(t0, np.ndarray) and t0.dtype == np.float32
    for other in (tg, t16, tt.numpy()):
        np.testing.assert_array_equal(np.isnan(other), ~masks)
        # float32 rounding of the luma may flip the rare near-ties of the argmax
        assert np.mean(angular_error_deg(other, t0)[masks] < 1e-3) > 0.99


def test_smoothing_in_bands_of_rows_matches_the_reference():
    # a view this size is smoothed in several bands of rows (the reference in one piece)
    rng = np.random.default_rng(8)
    y, x = np.mgrid[0:1100, 0:480].astype(np.float64)
    theta = 0.4 + 0.8 * np.sin(x / 60.0) * np.cos(y / 90.0)
    img = 0.5 + 0.3 * np.cos(2 * np.pi * (-x * np.sin(theta) + y * np.cos(theta)) / 4.5)
    img = (img + rng.normal(0, 0.02, img.shape)).astype(np.float32)
    ours, conf = orientation_maps(img[None])
    ref, ref_conf = reference_orientation(img)
    inner = (slice(16, -16), slice(16, -16))  # the reflected borders tie theta and pi - theta
    assert np.mean(angular_error_deg(ours[0][inner], ref[inner]) < 0.01) > 0.998
    np.testing.assert_allclose(conf[0][inner], ref_conf[inner], atol=0.01)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    img = torch.from_numpy(_test_image(6))[None]
    plain = OrientationConfig(smoothing=0.0)
    theta, conf = orientation_maps(img, None, plain)
    tc, cc = orientation_maps(img.cuda(), None, plain)
    assert tc.device.type == "cuda"
    assert np.mean(angular_error_deg(tc.cpu().numpy(), theta.numpy()) < 0.01) > 0.998
    np.testing.assert_allclose(cc.cpu().numpy(), conf.numpy(), atol=1e-4)


# ----------------------------------------------------------------------------- masking, files


def test_mask_sets_nan_and_zero_outside():
    img = stripes(1.0, 5.0).astype(np.float32)
    mask = np.zeros((S, S), bool)
    mask[20:70, 30:80] = True
    theta, conf = orientation_maps(img[None], mask[None].astype(np.uint8) * 255)
    assert np.isnan(theta[0][~mask]).all() and (conf[0][~mask] == 0).all()
    inside = theta[0][mask]
    assert np.isfinite(inside).all() and (inside >= 0).all() and (inside < np.pi).all()
    assert (conf[0][mask] > 0).all()


def test_save_load_round_trip(tmp_path):
    img = stripes(0.3, 5.0).astype(np.float32)
    mask = np.zeros((S, S), bool)
    mask[10:80, 5:90] = True
    theta, conf = orientation_maps(img[None], mask[None])
    paths = save_orientation(tmp_path, "view_007", theta[0], conf[0])
    assert [p.name for p in paths] == [
        "view_007_orient.npy",
        "view_007_conf.npy",
        "view_007_orient.png",
    ]
    t2, c2 = load_orientation(tmp_path, "view_007")
    assert t2.dtype == np.float32 and c2.dtype == np.float32
    np.testing.assert_array_equal(t2, theta[0])  # NaNs in the same places
    np.testing.assert_array_equal(c2, conf[0])
    png = cv2.imread(str(paths[2]))
    assert png.shape == (S, S, 3)
    assert (png[~mask] == 0).all() and png[mask].max() > 200
    # torch tensors and float64 are accepted; theta just below pi stays below pi
    t3 = torch.full((4, 5), np.nextafter(np.pi, 0), dtype=torch.float64)
    save_orientation(tmp_path, "edge", t3, torch.ones(4, 5), preview=False)
    t4, _ = load_orientation(tmp_path, "edge")
    assert (t4 >= 0).all() and (t4 < np.pi).all()
    assert not (tmp_path / "edge_orient.png").exists()


def test_preview_colours():
    theta = np.array([[0.0, np.pi / 2, np.nan], [np.pi / 4, 3 * np.pi / 4, 0.0]], np.float32)
    conf = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 0.5]], np.float32)
    bgr = orientation_preview(theta, conf, vmax=1.0)
    assert bgr.dtype == np.uint8 and bgr.shape == (2, 3, 3)
    np.testing.assert_array_equal(bgr[0, 0], [0, 0, 255])  # horizontal: red
    np.testing.assert_array_equal(bgr[0, 1], [255, 255, 0])  # vertical: hue 180 = cyan
    np.testing.assert_array_equal(bgr[0, 2], [0, 0, 0])  # outside the mask: black
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    assert abs(int(hsv[1, 0, 0]) - 45) <= 1 and abs(int(hsv[1, 1, 0]) - 135) <= 1  # hue = 2 theta
    assert abs(int(bgr[1, 2].max()) - 128) <= 1  # value = conf / vmax


def test_angular_error_is_undirected():
    assert angular_error_deg(0.0, np.pi - np.radians(1)) == pytest.approx(1.0)
    assert angular_error_deg(0.1, 0.1 + np.pi) == pytest.approx(0.0, abs=1e-9)
    assert angular_error_deg(0.0, np.pi / 2) == pytest.approx(90.0)
    assert angular_error_deg(np.radians(170), np.radians(10)) == pytest.approx(20.0)
    assert np.isnan(angular_error_deg(np.nan, 0.0))
    t = angular_error_deg(torch.tensor([0.0, 3.0]), torch.tensor([np.pi, 0.0]))
    np.testing.assert_allclose(t.numpy(), [0.0, np.degrees(np.pi - 3.0)], atol=1e-4)


# ----------------------------------------------------------------------------- bad input

GOOD = np.zeros((2, 32, 32), np.float32)
MASK = np.ones((2, 32, 32), bool)


@pytest.mark.parametrize(
    ("images", "masks", "match"),
    [
        (np.zeros((32, 32)), None, "must be \\(B, H, W\\)"),
        (np.zeros((2, 32, 32, 2)), None, "must be \\(B, H, W\\)"),
        (GOOD.astype(np.int32), MASK, "uint8, uint16 or float"),
        (np.full((1, 32, 32), np.nan, np.float32), None, "NaN"),
        (GOOD, MASK[:, :31], "masks must be"),
        (GOOD, MASK[:1], "masks must be"),
        (GOOD, np.stack([MASK[0], ~MASK[1]]), "mask of view 1 is empty"),
        (GOOD, MASK.astype(object), "masks must be bool"),
        (np.zeros((1, 6, 32), np.float32), None, "too small"),
        ([], None, "no images"),
        ("image.png", None, "numpy array or torch tensor"),
    ],
)
def test_bad_inputs_raise_one_line_errors(images, masks, match):
    with pytest.raises(GroomfitError, match=match) as info:
        orientation_maps(images, masks)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_orient": 1},
        {"n_orient": 181},
        {"n_orient": 8.0},
        {"ksize": 16},
        {"sigma": 0.0},
        {"wavelength": float("nan")},
        {"response": "odd"},
        {"iterations": -1},
        {"eps": -1.0},
        {"smoothing": -1.0},
        {"subbin": 1},
    ],
)
def test_bad_config_raises(kwargs):
    """Every bad config field is a GroomfitError."""
    with pytest.raises(GroomfitError):
        OrientationConfig(**kwargs)


def test_filter_responses_checks_its_input():
    with pytest.raises(GroomfitError, match="\\(B, 1, H, W\\)"):
        filter_responses(torch.zeros(2, 32, 32))
    with pytest.raises(GroomfitError, match="too small"):
        filter_responses(torch.zeros(1, 1, 8, 32))


def test_config_accepts_180_orientations():
    config = OrientationConfig(n_orient=180)
    theta, _ = orientation_maps(stripes(0.5, 4.5, size=48)[None].astype(np.float32), None, config)
    assert np.median(angular_error_deg(theta[0, 12:-12, 12:-12], 0.5)) < 0.2


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(GroomfitError, match="v_orient.npy: no such file"):
        load_orientation(tmp_path, "v")
    np.save(tmp_path / "v_orient.npy", np.zeros((4, 5), np.float32))
    np.save(tmp_path / "v_conf.npy", np.zeros((4, 6), np.float32))
    with pytest.raises(GroomfitError, match="v_conf.npy: size"):
        load_orientation(tmp_path, "v")
    np.save(tmp_path / "v_conf.npy", np.zeros((4, 5), np.float32))
    np.save(tmp_path / "v_orient.npy", np.full((4, 5), 4.0, np.float32))
    with pytest.raises(GroomfitError, match="outside \\[0, pi\\)"):
        load_orientation(tmp_path, "v")
    (tmp_path / "v_orient.npy").write_bytes(b"not numpy")
    with pytest.raises(GroomfitError, match="v_orient.npy: not a readable"):
        load_orientation(tmp_path, "v")
    np.save(tmp_path / "v_orient.npy", np.zeros((4, 5, 2), np.float32))
    with pytest.raises(GroomfitError, match="float \\(H, W\\)"):
        load_orientation(tmp_path, "v")
    with pytest.raises(GroomfitError, match="does not exist"):
        save_orientation(tmp_path / "missing", "v", np.zeros((4, 5)), np.zeros((4, 5)))
    with pytest.raises(GroomfitError, match="differ in size"):
        save_orientation(tmp_path, "v", np.zeros((4, 5)), np.zeros((5, 4)))
