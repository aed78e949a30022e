"""``groomfit eval prior`` (the shipped weights on real and held-out grooms, the
upsamplers' penetration, --smooth) and ``groomfit eval recon`` (scores of a
groom against the truth, bad input)."""

import json

import numpy as np
import pytest
import torch

from prior.formats import read_curves, write_curves
from prior.strands import Curves, Strands
from prior.synth import generate
from prior.weights import WEIGHTS_DIR
from recon.metrics import metric_keys, scores
from tests.apps.conftest import cli
from tests.conftest import random_curves, run_cli

MM = 1e-3
shipped = pytest.mark.skipif(
    not (WEIGHTS_DIR / "hairstyle_vae.safetensors").exists(), reason="no shipped weights yet"
)


@shipped
def test_eval_prior_on_real_grooms(real_dev, capsys):
    assert cli("eval", "prior", "--grooms", real_dev / "sintel" / "sintel_hair.tfx", "--json") == 0
    m = json.loads(capsys.readouterr().out)
    assert m["strands"] == 228 and 0 < m["strand_vae_pos_err_mm"] < 20


@shipped
def test_eval_prior_heldout_keys(capsys):
    assert cli("eval", "prior", "--per-category", "1", "--upsampler-per-category", "0",
               "--json") == 0  # fmt: skip
    m = json.loads(capsys.readouterr().out)
    for k in ("strand_vae_pos_err_mm", "strand_vae_loc_err_mm", "hairstyle_vae_pos_err_mm",
              "hairstyle_vae_loc_err_mm", "baldness_iou", "messiness_rel_mm"):  # fmt: skip
        assert np.isfinite(m[k]), k
    from prior.synth import RECIPES

    assert m["grooms"] == len(RECIPES)


@shipped
def test_eval_prior_reports_the_upsamplers_penetration(capsys, monkeypatch, parting_penetration):
    import prior.evaluate as ev
    from prior.synth import RECIPES

    monkeypatch.setattr(ev, "RECIPES", {"centre_part": RECIPES["centre_part"]})  # keep it short
    assert cli("eval", "prior", "--per-category", 1, "--upsampler-per-category", 1, "--json") == 0
    m = json.loads(capsys.readouterr().out)
    assert m["grooms"] == 1
    # the held-out parting's penetration per method, as upsampling it here gives
    per = parting_penetration
    assert m["nn_penetration_permille"] == pytest.approx(per["nearest"], abs=1e-9)
    assert m["bilinear_penetration_permille"] == pytest.approx(per["bilinear"], abs=1e-9)
    assert m["upsampler_penetration_permille"] == pytest.approx(per["neural"], abs=1e-9)
    # a parting: bilinear blends across it, nearest does not, the upsampler mostly not
    assert m["bilinear_penetration_permille"] > m["upsampler_penetration_permille"]
    assert m["bilinear_penetration_permille"] > m["nn_penetration_permille"]


@shipped
def test_eval_prior_smooth_reads_coarse_curves_as_splines(tmp_path, capsys, head):
    from prior.strands import resample_polylines

    # a synthetic wavy groom stored as 21-vertex polylines, like harolongo.data
    pts = generate("shoulder_wavy", 1, roots=300, head=head).strands.points.numpy()
    coarse = resample_polylines(pts.reshape(-1, 3), np.full(len(pts), 100), 21)[0]
    path = tmp_path / "coarse.ply"
    write_curves(path, Curves(coarse.reshape(-1, 3), np.full(len(pts), 21)))
    errors = {}
    for extra in ([], ["--smooth"]):
        assert cli("eval", "prior", "--grooms", str(path), "--json", *extra) == 0
        errors[bool(extra)] = json.loads(capsys.readouterr().out)["strand_vae_pos_err_mm"]
    # the straight segments' corners are what the strand-VAE cannot represent
    assert errors[True] < 0.8 * errors[False]
    assert cli("eval", "prior", "--smooth") == 2


@pytest.fixture(scope="module")
def groom() -> np.ndarray:
    """A guide-level synthetic groom, ``(N, 100, 3)`` float32 metres."""
    return generate("long_wavy", 0, roots="guide").strands.points.numpy()


def test_cli_eval_recon(tmp_path, groom, capsys):
    g = groom[::4]
    gt, pred = tmp_path / "gt.data", tmp_path / "pred.ply"
    write_curves(gt, Strands(torch.from_numpy(g)).to_curves())
    shifted = g[::2] + np.array([1.5 * MM, 0.0, 0.0], dtype=np.float32)
    write_curves(pred, Strands(torch.from_numpy(shifted)).to_curves())
    r = run_cli("eval", "recon", str(pred), str(gt), "--json")
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # a short scoring shows no progress
    out = json.loads(r.stdout)
    assert set(metric_keys()) <= set(out)
    assert out["pred_strands"] == len(g[::2]) and out["gt_points"] == len(g) * 100
    assert out["precision_2mm_20deg"] == 1.0 and out["recall_2mm_20deg"] < 0.9
    # the in-process text form gives the same numbers
    assert cli("eval", "recon", str(gt), str(gt)) == 0
    lines = dict(ln.split(": ") for ln in capsys.readouterr().out.strip().splitlines())
    assert float(lines["f1_3mm_30deg"]) == 1.0 and float(lines["chamfer_mm"]) == 0.0
    # on the stored vertices: the scores of recon.metrics, to the last bit
    assert cli("eval", "recon", pred, gt, "--resample", 0, "--json") == 0
    stored = json.loads(capsys.readouterr().out)
    assert {k: stored[k] for k in metric_keys()} == scores(read_curves(pred), read_curves(gt))
    assert stored["recall_4mm_40deg"] == out["recall_4mm_40deg"]


def test_cli_eval_recon_progress_on_stderr_only(tmp_path, groom, capsys, monkeypatch):
    from tqdm import tqdm

    import apps.cmd_eval

    g = groom[::4]
    gt, pred = tmp_path / "gt.data", tmp_path / "pred.data"
    write_curves(gt, Strands(torch.from_numpy(g)).to_curves())
    write_curves(pred, Strands(torch.from_numpy(g + np.float32(1.5 * MM))).to_curves())
    # as if scoring took longer than the delay: the bar shows, on stderr only
    monkeypatch.setattr(apps.cmd_eval, "PROGRESS_DELAY_S", 0.0)
    assert cli("eval", "recon", pred, gt, "--json") == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    total = out["pred_points"] + out["gt_points"]
    size = tqdm.format_sizeof(total)
    assert "scoring: 100%" in captured.err and f"{size}/{size}" in captured.err
    assert cli("eval", "recon", pred, gt, "--json", "--quiet") == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out) == out
    # --max-points: the bar counts the points actually scored
    assert cli("eval", "recon", pred, gt, "--max-points", 3000) == 0
    assert "6.00k/6.00k" in capsys.readouterr().err


def test_cli_eval_recon_resamples_in_blocks(tmp_path, groom, capsys, monkeypatch):
    import apps.cmd_eval
    from prior.strands import resample_polylines

    # ragged strands of 2 to 39 vertices, resampled a few strands at a time
    rng = np.random.default_rng(0)
    curves = random_curves(rng, 300, extras=False)
    path = tmp_path / "ragged.data"
    write_curves(path, curves)
    curves = read_curves(path)
    whole = resample_polylines(curves.points, curves.counts, 50)[0]
    monkeypatch.setattr(apps.cmd_eval, "_RESAMPLE_BLOCK", 1000)
    blocks = apps.cmd_eval._resampled(curves, 50)
    assert blocks.shape == whole.shape and blocks.dtype == np.float64
    np.testing.assert_allclose(blocks, whole, rtol=0, atol=1e-12)
    few = resample_polylines(curves.points, curves.counts, 5)[0]  # blocks bound by vertices in
    np.testing.assert_allclose(apps.cmd_eval._resampled(curves, 5), few, rtol=0, atol=1e-12)
    shifted = Curves(curves.points + np.float32(1.0 * MM), curves.counts)
    write_curves(tmp_path / "shifted.data", shifted)
    assert cli("eval", "recon", tmp_path / "shifted.data", path, "--resample", 50, "--json") == 0
    out = json.loads(capsys.readouterr().out)
    # the scores of the grooms resampled whole
    c = read_curves(tmp_path / "shifted.data")
    expect = scores(resample_polylines(c.points, c.counts, 50)[0], whole)
    for k in metric_keys():
        assert out[k] == pytest.approx(expect[k], rel=1e-12), k


def test_cli_eval_recon_bad_input_exits_2(tmp_path, capsys):
    good = tmp_path / "good.ply"
    line = np.arange(10)[:, None] * np.array([MM, 0.0, 0.0])  # 1 mm apart along +x
    write_curves(good, Curves(line, [10]))
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"not a groom at all")
    r = run_cli("eval", "recon", str(tmp_path / "missing.ply"), str(good))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "missing.ply" in r.stderr
    for argv in (
        ["eval", "recon", str(garbage), str(good)],
        ["eval", "recon", str(good), str(good), "--resample", "1"],
        ["eval", "recon", str(good), str(good), "--max-points", "-3"],
    ):
        assert cli(*argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "error" in err
