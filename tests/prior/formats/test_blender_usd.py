"""The USD that groomfit writes opens in Blender as hair curves (a ``CURVES`` object).

Runs ``benchmarks/check_blender.py`` in a subprocess under a Python that has
Blender's ``bpy`` module: the one named by ``GROOMFIT_BPY_PYTHON``, or this
interpreter when it can import bpy. Without either the Blender tests skip
(CI has no bpy). To run them::

    python3.11 -m venv /tmp/bpy-venv && /tmp/bpy-venv/bin/pip install 'bpy==4.2.0'
    GROOMFIT_BPY_PYTHON=/tmp/bpy-venv/bin/python .venv/bin/python -m pytest tests/prior/formats/test_blender_usd.py
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prior.formats import write_curves
from tests.conftest import REPO, random_curves

CHECK = REPO / "benchmarks" / "check_blender.py"


def _bpy_python() -> str | None:
    named = os.environ.get("GROOMFIT_BPY_PYTHON")
    if named:
        if not os.access(named, os.X_OK):
            pytest.fail(f"GROOMFIT_BPY_PYTHON={named} is not an executable")
        return named
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    return None


@pytest.fixture(scope="module")
def bpy_python() -> str:
    py = _bpy_python()
    if py is None:
        pytest.skip(
            "no bpy: set GROOMFIT_BPY_PYTHON to a Python with Blender's bpy module "
            "(pip install 'bpy==4.2.0' in a Python 3.11 venv)"
        )
    return py


def _check(python: str, path: Path, *extra: str) -> tuple[int, dict | None, str]:
    proc = subprocess.run(
        [python, str(CHECK), str(path), "--json", *extra],
        capture_output=True,
        text=True,
        timeout=300,
    )
    try:
        report = json.loads(proc.stdout)
    except json.JSONDecodeError:
        report = None
    return proc.returncode, report, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def groom():
    """30 ragged strands with widths, root UVs and guide flags, in metres."""
    return random_curves(np.random.default_rng(11), n=30, ragged=True, extras=True)


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usd"])
def test_blender_imports_usd_as_hair_curves(tmp_path, bpy_python, groom, ext):
    path = tmp_path / f"groom{ext}"
    write_curves(path, groom)
    n = len(groom.counts)
    rc, report, out = _check(bpy_python, path, "--expect-strands", str(n))
    assert report is not None, out
    assert rc == 0, out
    assert report["ok"] is True
    curves = [o for o in report["objects"] if o["type"] == "CURVES"]
    assert len(curves) == 1, report["objects"]
    hair = curves[0]
    assert hair["curves"] == n == report["strands"]
    assert hair["points"] == len(groom.points)
    assert hair["curve_types"] == ["POLY"]  # USD linear -> Blender poly curves
    assert {"groom_root_uv", "groom_guide"} <= set(hair["attributes"])
    # Blender's radius is USD's width / 2, in metres.
    assert hair["radius"][0] == pytest.approx(groom.widths.min() / 2, rel=1e-4)
    assert hair["radius"][1] == pytest.approx(groom.widths.max() / 2, rel=1e-4)
    # Metres stay metres; Y-up becomes Blender's Z-up: Blender (x, y, z) = (x, -z, y).
    size = groom.points.max(axis=0) - groom.points.min(axis=0)
    np.testing.assert_allclose(hair["bbox_size"], size[[0, 2, 1]], atol=1e-5)


def test_check_fails_on_a_strand_count_mismatch(tmp_path, bpy_python, groom):
    path = tmp_path / "groom.usdc"
    write_curves(path, groom)
    n = len(groom.counts)
    rc, report, out = _check(bpy_python, path, "--expect-strands", str(n + 1))
    assert rc == 1, out
    assert report is not None and report["ok"] is False
    assert report["strands"] == n and report["expected_strands"] == n + 1


def test_check_says_when_there_is_no_bpy(tmp_path, groom):
    """Under a Python without bpy (as on CI) the script says so and exits 2."""
    if importlib.util.find_spec("bpy") is not None:
        pytest.skip("this Python has bpy")
    path = tmp_path / "groom.usda"
    write_curves(path, groom)
    rc, report, out = _check(sys.executable, path, "--expect-strands", "30")
    assert rc == 2 and report is None
    assert "no bpy" in out
