"""``groomfit convert``: a damaged file fails in one line, and real grooms survive a
conversion and back point for point."""

import numpy as np
import pytest

from prior.formats import read_curves, write_curves
from tests.apps.conftest import cli
from tests.conftest import random_curves, run_cli


def test_truncated_data_cli_exit_2_one_line(tmp_path):
    good = tmp_path / "good.data"
    write_curves(good, random_curves(np.random.default_rng(0), n=6))
    data = good.read_bytes()
    bad = tmp_path / "bad.data"
    bad.write_bytes(data[: len(data) // 2])
    r = run_cli("convert", str(bad), str(tmp_path / "out.usda"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.data" in lines[0] and "truncated" in lines[0]
    assert "Traceback" not in r.stderr and not (tmp_path / "out.usda").exists()


@pytest.mark.parametrize("ext", ["usda", "hair", "ply", "usdc"])
def test_convert_and_back_preserves_every_point(real_dev, tmp_path, ext):
    src = real_dev / "digital-salon" / "harolongo.data"
    mid = tmp_path / f"x.{ext}"
    back = tmp_path / "back.data"
    assert cli("convert", src, mid) == 0
    assert cli("convert", mid, back, "--units", "cm") == 0
    a = read_curves(src, units="cm")
    b = read_curves(back, units="cm")
    np.testing.assert_array_equal(a.counts, b.counts)
    err_file_units = np.abs(a.points - b.points).max() * 100.0  # metres -> cm
    assert err_file_units < 1e-4
