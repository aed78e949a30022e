"""``groomfit train``: the strand-VAE, hairstyle-VAE and freq-PCA runs end to end
on a tiny dataset (resume, DDP, export, GroomPrior), and the upsampler's."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from prior.synth.dataset import build_dataset
from tests.apps.conftest import cli


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory, head):
    out = tmp_path_factory.mktemp("data") / "ds"
    build_dataset(out, per_category=3, test_per_category=1, categories=["bob", "crown_bald"])
    return out


ARGS = ["--hidden", "32", "--batch", "256", "--eval-every", "3"]


def _weights(run):
    from safetensors.torch import load_file

    return load_file(str(run / "model.safetensors"))


def _train(data, out, steps: int, *extra: str) -> int:
    argv = ["train", "strand-vae", "--data", str(data), "-o", str(out), "--max-steps", str(steps)]
    return cli(*argv, *ARGS, *extra)


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(tiny_data, tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert _train(tiny_data, full, 6) == 0
    assert _train(tiny_data, part, 3) == 0
    assert _train(tiny_data, part, 6, "--resume") == 0
    a, b = _weights(full), _weights(part)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6)
    log = json.loads((full / "log.json").read_text())
    assert [r["step"] for r in log] == [3, 6] and "pos_err_mm" in log[-1]
    assert (full / "loss.png").exists() and (full / "log.csv").exists()


def test_run_folder_errors(tiny_data, tmp_path, capsys):
    run = tmp_path / "r"
    assert _train(tiny_data, run, 2) == 0
    # a second run into the same folder must not overwrite it silently
    assert _train(tiny_data, run, 2) == 2
    assert "--resume" in capsys.readouterr().err
    assert _train(tmp_path / "nope", tmp_path / "x", 2) == 2
    assert cli("train", "hairstyle-vae", "--data", str(tiny_data), "-o", str(tmp_path / "h")) == 2


def test_hairstyle_vae_trains_on_a_strand_vae_and_groomprior_loads_both(tiny_data, tmp_path):
    sv = tmp_path / "sv"
    assert _train(tiny_data, sv, 3) == 0
    hv = tmp_path / "hv"
    assert cli("train", "hairstyle-vae", "--data", str(tiny_data), "-o", str(hv), "--strand-vae",
               str(sv / "model.safetensors"), "--channels", "16", "--batch", "4", "--max-steps", "3",
               "--eval-every", "3") == 0  # fmt: skip
    meta = json.loads((hv / "model.json").read_text())
    assert {"pos_err_mm", "loc_err_mm", "baldness_iou", "messiness_rel_mm"} <= set(meta["metrics"])
    # the denoising noise and the samples' penetration term are on by default
    assert "sample_pen" in (hv / "log.csv").read_text().splitlines()[0]
    for flag in ("--input-noise", "--pen-weight"):
        assert cli("train", "hairstyle-vae", "--data", str(tiny_data), "-o", str(tmp_path / "bad"),
                   "--strand-vae", str(sv / "model.safetensors"), flag, "-1") == 2  # fmt: skip
    weights = tmp_path / "weights"
    weights.mkdir()
    (weights / "strand_vae.safetensors").write_bytes((sv / "model.safetensors").read_bytes())
    (weights / "hairstyle_vae.safetensors").write_bytes((hv / "model.safetensors").read_bytes())
    from prior.model import GroomPrior

    prior = GroomPrior.load(weights)
    with torch.no_grad():
        h = prior.sample(seed=3, count=2)
        assert torch.equal(h, prior.sample(seed=3, count=2))
        g = prior.decode(h)
        t = len(prior.texels)
        assert g.strands.shape == (2, t, 100, 3) and g.present.shape == (2, t)
        torch.testing.assert_close(g.strands[:, :, 0], prior.roots.expand(2, -1, -1))
        torch.testing.assert_close(prior.decode_latents(g.latents), g.strands)
        h2 = prior.encode(g.strands, g.present)
        assert h2.shape == (2, prior.latent_size)
        mid = prior.interpolate(h[:1], h[1:], 0.5)
        torch.testing.assert_close(mid, (h[:1] + h[1:]) / 2)
        torch.testing.assert_close(prior.arithmetic(h[:1], h[:1], h[1:]), h[1:])
    out = tmp_path / "s.usda"
    assert cli("sample", "--seed", "1", "-o", str(out), "--weights", str(weights)) == 0
    assert cli("interpolate", "seed:1", str(out), "--steps", "3", "-o", str(tmp_path / "i"),
               "--weights", str(weights)) == 0  # fmt: skip
    assert len(list((tmp_path / "i").glob("step_*.usda"))) == 3


def test_torchrun_two_processes(tiny_data, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "GROOMFIT_DDP_BACKEND": "gloo", "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_port",
            "29517",
            "-m",
            "apps",
            "train",
            "strand-vae",
            "--data",
            str(tiny_data),
            "-o",
            str(run),
            "--max-steps",
            "4",
            "--hidden",
            "32",
            "--batch",
            "128",
            "--eval-every",
            "2",
            "--threads",
            "1",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (run / "model.safetensors").exists()
    assert [row["step"] for row in json.loads((run / "log.json").read_text())] == [2, 4]


def test_spatial_strand_vae_and_freq_pca_train_on_the_same_data(tiny_data, tmp_path):
    from prior.freq_pca import load_freq_pca
    from prior.weights import load_strand_vae

    sv = tmp_path / "spatial"
    assert _train(tiny_data, sv, 3, "--representation", "spatial") == 0
    vae = load_strand_vae(sv / "model.safetensors")
    assert vae.cfg.representation == "spatial" and vae.code_std.shape == (297,)
    run = tmp_path / "pca"
    assert cli("train", "freq-pca", "--data", str(tiny_data), "-o", str(run), "--components",
               "8", "--hairstyle-components", "4", "--json") == 0  # fmt: skip
    meta = json.loads((run / "model.json").read_text())
    assert meta["network"] == "freq-pca" and meta["config"]["components"] == 8
    for key in ("strand_pos_err_mm", "hairstyle_pos_err_mm", "baldness_iou", "messiness_rel_mm",
                "strand_messiness_rel_mm"):  # fmt: skip
        assert np.isfinite(meta["metrics"][key]), key
    prior = load_freq_pca(run / "model.safetensors")
    assert prior.strand_size == 8 and prior.hairstyle_size == 4  # 6 training grooms x 2 mirrors
    with torch.no_grad():
        g = prior.decode_hairstyle(prior.hairstyle_candidates(0, 2))
    assert g.strands.shape == (2, len(prior.texels), 100, 3) and torch.isfinite(g.strands).all()
    assert cli("train", "freq-pca", "--data", str(tiny_data), "-o", str(tmp_path / "b"),
               "--components", "0") == 2  # fmt: skip
    from prior import GroomfitError

    with pytest.raises(GroomfitError, match="not a 'freq-pca'"):
        load_freq_pca(sv / "model.safetensors")


def test_fixed_decay_drops_the_rate_at_its_steps_and_resumes_only_with_them(tiny_data, tmp_path,
                                                                            capsys):  # fmt: skip
    run, full = tmp_path / "r", tmp_path / "full"
    assert _train(tiny_data, run, 6, "--decay-at", "4") == 0
    log = json.loads((run / "log.json").read_text())
    # the rate logged at step 3 is the first one; the drop happens after step 4
    assert [(r["step"], r["lr"]) for r in log] == [(3, 1e-3), (6, pytest.approx(1e-4))]
    assert _train(tiny_data, run, 9, "--resume") == 2  # plateau schedule on a fixed-decay run
    assert "lr drops" in capsys.readouterr().err
    assert _train(tiny_data, run, 9, "--resume", "--decay-at", "4") == 0
    assert _train(tiny_data, full, 9, "--decay-at", "4") == 0
    a, b = _weights(full), _weights(run)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6)
    for bad in (
        ["--decay-at", "5", "3"],
        ["--decay-at", "0"],
        ["--decay-at", "3", "--patience", "2"],
    ):
        assert _train(tiny_data, tmp_path / "bad", 4, *bad) == 2


def test_upsampler_trains_resumes_and_its_weights_load(tmp_path, monkeypatch):
    import prior.evaluate as ev
    from prior.head import DENSE_RES
    from prior.synth import generate
    from prior.upsampler import Upsampler

    # the held-out penetration (3 upsamplings of each test groom) is most of a run's
    # time: the first run records a stand-in, the resumed one the real thing on one groom
    real = ev.upsampler_penetration
    zero = {f"{m}_strand": 0.0 for m in ("nearest", "bilinear", "neural")}
    monkeypatch.setattr(ev, "upsampler_penetration",
                        lambda model, **kw: {"rows": [], "mean": zero, "grooms": 0})  # fmt: skip
    run = tmp_path / "up"
    args = ["train", "upsampler", "-o", run, "--categories", "buzz", "--grooms-per-category", 1,
            "--width", 4, "--kernel", 3, "--crop", 16, 24, "--batch", 2, "--eval-every", 2,
            "--threads", 1]  # fmt: skip
    assert cli(*args, "--max-steps", 2) == 0
    assert json.loads((run / "model.json").read_text())["metrics"]["penetration_grooms"] == 0
    assert cli(*args, "--max-steps", 2) == 2  # the run exists: --resume or a new -o
    monkeypatch.setattr(ev, "upsampler_penetration",
                        lambda model, **kw: real(model, per_category=1, **kw))  # fmt: skip
    assert cli(*args, "--max-steps", 4, "--resume") == 0
    assert sorted(p.name for p in (run / "pairs").iterdir()) == [
        "test-buzz-1000000.npz", "train-buzz-0.npz"]  # fmt: skip
    meta = json.loads((run / "model.json").read_text())
    assert meta["steps"] == 4 and meta["config"]["width"] == 4
    assert {"texel_err_mm", "upsampler_penetration_permille", "bilinear_penetration_permille",
            "nn_penetration_permille"} <= set(meta["metrics"])  # fmt: skip
    assert meta["metrics"]["penetration_grooms"] == 1  # the resumed run's own evaluation
    up = Upsampler.load(run / "model.safetensors")
    groom = generate("centre_part", 1_000_000, roots="guide")
    w = up.weight_map(groom.strands, texels=groom.texels)
    assert w.shape == (5, *DENSE_RES) and torch.isfinite(w).all()


def test_upsampler_training_refuses_bad_arguments(tmp_path):
    base = ["train", "upsampler", "-o", tmp_path / "x"]
    assert cli(*base, "--data", tmp_path) == 2
    assert cli(*base, "--categories", "nonsense") == 2
    assert cli(*base, "--gan-weight", 0, "--rec-weight", 0) == 2
    assert cli(*base, "--pen-weight", -1) == 2
    assert cli("train", "strand-vae", "-o", tmp_path / "y") == 2  # needs --data
    assert not (tmp_path / "x").exists()


def test_checkpoints_are_picked_on_training_grooms_with_augmentation(tiny_data, tmp_path, head):
    """No test split at all: the validation grooms are carved from train, and
    the augmentation (on unless --no-augment) changes what the network sees."""
    data = tmp_path / "ds"
    build_dataset(data, per_category=3, test_per_category=0, categories=["bob"])
    aug, plain = tmp_path / "aug", tmp_path / "plain"
    assert _train(data, aug, 3) == 0
    assert _train(data, plain, 3, "--no-augment") == 0
    meta = json.loads((aug / "model.json").read_text())
    assert meta["metrics_split"] == "validation"
    saved = torch.load(aug / "checkpoint.pt", weights_only=True)
    assert saved["config"]["augment"]["bend"] > 0
    assert torch.load(plain / "checkpoint.pt", weights_only=True)["config"]["augment"] is None
    a, b = _weights(aug), _weights(plain)
    assert any(not torch.equal(a[k], b[k]) for k in a)
    # picking on the test split, as the runs before the validation split did
    assert (
        _train(data, tmp_path / "t", 3, "--select-on", "test") == 2
    )  # this data has no test split
    assert _train(tiny_data, tmp_path / "u", 3, "--select-on", "test") == 0
    assert json.loads((tmp_path / "u" / "model.json").read_text())["metrics_split"] == "test"
