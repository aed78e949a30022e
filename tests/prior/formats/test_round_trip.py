"""Every writable format round-trips points, counts and what it can store."""

import numpy as np
import pytest

from prior.formats import (
    WRITE_EXTENSIONS,
    alembic,
    read_curves,
    read_curves_with_units,
    write_curves,
)
from prior.formats.common import UNIT_SCALE
from tests.conftest import random_curves

# what each format stores besides points and counts
STORES = {
    ".data": set(),
    ".hair": {"widths"},
    ".ply": {"widths", "root_uv", "guide"},
    ".usd": {"widths", "root_uv", "guide"},
    ".usda": {"widths", "root_uv", "guide"},
    ".usdc": {"widths", "root_uv", "guide"},
    ".abc": {"widths", "root_uv", "guide"},
}


def _formats():
    return [
        pytest.param(
            ext,
            id=ext,
            marks=[
                pytest.mark.skipif(ext == ".abc" and not alembic.available(), reason="no alembic3d")
            ],
        )
        for ext in WRITE_EXTENSIONS
    ]


@pytest.mark.parametrize("ext", _formats())
@pytest.mark.parametrize("units", ["m", "cm"])
def test_round_trip(tmp_path, ext, units):
    c = random_curves(np.random.default_rng(7), n=25)
    path = tmp_path / f"groom{ext}"
    write_curves(path, c, units=units)
    # .data stores no units: say them when reading
    back = read_curves(path, units=units if ext == ".data" else None)
    np.testing.assert_array_equal(back.counts, c.counts)
    np.testing.assert_allclose(back.points, c.points, atol=1e-7 if units == "m" else 1e-6)
    for attr in ("widths", "root_uv", "guide"):
        if attr in STORES[ext]:
            np.testing.assert_allclose(getattr(back, attr), getattr(c, attr), rtol=1e-6)


@pytest.mark.parametrize("ext", _formats())
def test_writes_are_atomic(tmp_path, ext, monkeypatch):
    """A failing write leaves the previous file untouched and no temp files."""
    c = random_curves(np.random.default_rng(8), n=5)
    path = tmp_path / f"groom{ext}"
    write_curves(path, c)
    before = path.read_bytes()
    import prior.formats.common as common

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(common.os, "replace", boom)
    with pytest.raises(RuntimeError):
        write_curves(path, random_curves(np.random.default_rng(9), n=3))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.parametrize("units", ["m", "cm", "mm"])
def test_units_are_guessed_from_size_when_unstored(tmp_path, real_dev, units):
    c = read_curves(real_dev / "digital-salon" / "harolongo.data")
    path = tmp_path / "g.data"
    write_curves(path, c, units=units)  # .data stores no units
    back, scale, how = read_curves_with_units(path)
    assert how == "guessed" and scale == UNIT_SCALE[units]
    np.testing.assert_allclose(back.points, c.points, atol=1e-6)


def test_stored_units_win_and_given_units_override(tmp_path):
    c = random_curves(np.random.default_rng(10), n=10)
    path = tmp_path / "g.ply"
    write_curves(path, c, units="mm")
    back, scale, how = read_curves_with_units(path)
    assert how == "stored" and scale == 0.001
    _, scale, how = read_curves_with_units(path, units="cm")
    assert how == "given" and scale == 0.01


@pytest.mark.parametrize("block", [1 << 20, 7, 1])
def test_data_reader_gathers_ragged_strands_in_blocks(tmp_path, monkeypatch, block):
    """The .data reader's block-wise gather (bounded memory) and its one-copy path
    for equal counts give exactly the stored vertices, empty strands skipped."""
    import struct

    import prior.formats.usc_data as usc

    monkeypatch.setattr(usc, "_BLOCK", block)
    rng = np.random.default_rng(1)
    for counts in (rng.integers(0, 30, 400), np.full(50, 12)):
        pts = rng.normal(size=(int(counts.sum()), 3)).astype("<f4")
        parts, o = [struct.pack("<i", len(counts))], 0
        for n in counts:
            parts += [struct.pack("<i", int(n)), pts[o : o + n].tobytes()]
            o += n
        path = tmp_path / "g.data"
        path.write_bytes(b"".join(parts))
        curves, scale = usc.read(path)
        assert scale is None and list(curves.counts) == [int(n) for n in counts if n > 0]
        np.testing.assert_array_equal(curves.points, pts)
