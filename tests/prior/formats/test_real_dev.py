"""Real grooms made by others (../shared/data/real-dev)."""

import numpy as np

from prior.formats import read_curves


def test_sintel_tfx_reads_as_228_by_32(real_dev):
    c = read_curves(real_dev / "sintel" / "sintel_hair.tfx")
    assert len(c) == 228 and c.uniform_count() == 32
    # Blender units guessed as centimetres: a head-sized groom in metres
    assert 0.1 < np.ptp(c.points[:, 1]) < 0.5


def test_harolongo_reads_in_metres(real_dev):
    c = read_curves(real_dev / "digital-salon" / "harolongo.data")
    assert len(c) == 7905 and c.uniform_count() == 21
    np.testing.assert_allclose(c.points.min(0), [-0.118, -0.143, -0.186], atol=2e-3)
