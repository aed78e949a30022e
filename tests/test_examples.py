import importlib.util

import numpy as np

from prior.formats import read_curves
from tests.conftest import REPO


def test_export_synthetic_groom_example(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "example", REPO / "examples" / "export_synthetic_groom.py"
    )
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    result = example.main("bob", 1, tmp_path, roots=300)
    assert result["strands"] == 300 and result["length_median_cm"] > 5
    usd = read_curves(tmp_path / "bob.usdc")
    assert len(usd) == 300
    if len(result["files"]) == 2:  # the Alembic extra is installed
        abc = read_curves(tmp_path / "bob.abc")
        np.testing.assert_allclose(abc.points, usd.points, atol=1e-6)
