"""Real grooms made by others (../shared/data/real-dev)."""

import numpy as np
import pytest

from prior.formats import read_curves
from tests.conftest import run_cli


def test_sintel_tfx_reads_as_228_by_32(real_dev):
    c = read_curves(real_dev / "sintel" / "sintel_hair.tfx")
    assert len(c) == 228 and c.uniform_count() == 32
    # Blender units guessed as centimetres: a head-sized groom in metres
    assert 0.1 < np.ptp(c.points[:, 1]) < 0.5


def test_harolongo_reads_in_metres(real_dev):
    c = read_curves(real_dev / "digital-salon" / "harolongo.data")
    assert len(c) == 7905 and c.uniform_count() == 21
    np.testing.assert_allclose(c.points.min(0), [-0.118, -0.143, -0.186], atol=2e-3)


@pytest.mark.parametrize("ext", ["usda", "hair", "ply", "usdc"])
def test_convert_and_back_preserves_every_point(real_dev, tmp_path, ext):
    src = real_dev / "digital-salon" / "harolongo.data"
    mid = tmp_path / f"x.{ext}"
    back = tmp_path / "back.data"
    r = run_cli("convert", str(src), str(mid))
    assert r.returncode == 0, r.stderr
    r = run_cli("convert", str(mid), str(back), "--units", "cm")
    assert r.returncode == 0, r.stderr
    a = read_curves(src, units="cm")
    b = read_curves(back, units="cm")
    np.testing.assert_array_equal(a.counts, b.counts)
    err_file_units = np.abs(a.points - b.points).max() * 100.0  # metres -> cm
    assert err_file_units < 1e-4
