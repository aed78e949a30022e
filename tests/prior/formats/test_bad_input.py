"""Bad files fail with one line that names the file and the problem; unusual but
valid ones still read."""

import struct

import numpy as np
import pytest

from prior.formats import FormatError, read_curves, write_curves
from prior.strands import Curves
from tests.conftest import random_curves


def _write(tmp_path, name, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def _good(tmp_path, ext):
    p = tmp_path / f"good{ext}"
    write_curves(p, random_curves(np.random.default_rng(0), n=6))
    return p.read_bytes()


@pytest.mark.parametrize(
    "name, data, message",
    [
        ("empty.data", b"", "truncated"),
        ("neg.data", struct.pack("<i", -3), "negative strand count"),
        ("huge.data", struct.pack("<i", 10**6) + b"\0" * 16, "header says 1000000 strands"),
        ("negn.data", struct.pack("<ii", 1, -2), "negative vertex count"),
        ("tail.data", struct.pack("<ii", 1, 1) + b"\0" * 12 + b"xx", "unexpected bytes"),
        ("nan.data", struct.pack("<ii3f", 1, 1, float("nan"), 0, 0), "NaN"),
        ("zero.data", struct.pack("<i", 0), "no strands"),
        ("sig.hair", b"HAIX" + b"\0" * 124, "no HAIR signature"),
        ("short.hair", b"HAIR" + b"\0" * 20, "shorter than the 128-byte header"),
        ("sig.ply", b"plx\n", "not a PLY file"),
        ("nohead.ply", b"ply\nformat ascii 1.0\n", "no end_header"),
        ("short.tfx", b"\0" * 40, "shorter than the 160-byte header"),
        ("junk.usda", b"#usda 1.0\n(((", "USD cannot open it"),
        ("junk.abc", b"not alembic", "Alembic"),
    ],
)
def test_bad_files(tmp_path, name, data, message):
    p = _write(tmp_path, name, data)
    with pytest.raises(FormatError) as e:
        read_curves(p)
    text = str(e.value)
    assert name in text and message in text and "\n" not in text


def test_hair_counts_mismatch(tmp_path):
    data = bytearray(_good(tmp_path, ".hair"))
    struct.pack_into("<I", data, 8, 999)  # point count
    p = _write(tmp_path, "count.hair", bytes(data))
    with pytest.raises(FormatError, match="segments imply"):
        read_curves(p)


def test_ply_counts_mismatch_and_missing_strand_element(tmp_path):
    header = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    body = b"0 0 0\n1 1 1\n2 2 2\n"
    p = _write(tmp_path, "nostrand.ply", header + b"end_header\n" + body)
    with pytest.raises(FormatError, match="no strand element"):
        read_curves(p)
    p = _write(
        tmp_path,
        "mismatch.ply",
        header + b"element strand 1\nproperty int vertex_count\nend_header\n" + body + b"2\n",
    )
    with pytest.raises(FormatError, match="sum to 2 but there are 3"):
        read_curves(p)
    ok = _write(
        tmp_path,
        "ascii.ply",
        header + b"element strand 1\nproperty int vertex_count\nend_header\n" + body + b"3\n",
    )
    c = read_curves(ok, units="m")
    np.testing.assert_array_equal(c.points[2], [2, 2, 2])


def test_tfx_truncated_and_bad_version(tmp_path):
    head = struct.pack("<f7I32I", 4.0, 10, 32, 160, 0, 0, 0, 0, *([0] * 32))
    p = _write(tmp_path, "trunc.tfx", head + b"\0" * 100)
    with pytest.raises(FormatError, match="truncated"):
        read_curves(p)
    head = struct.pack("<f7I32I", 2.0, 1, 2, 160, 0, 0, 0, 0, *([0] * 32))
    p = _write(tmp_path, "v2.tfx", head + b"\0" * 32)
    with pytest.raises(FormatError, match="unsupported TressFX version 2"):
        read_curves(p)


def test_tfx_v3_reads(tmp_path):
    pts = np.random.default_rng(0).normal(size=(3, 4, 4)).astype("<f4")
    head = struct.pack("<f7I32I", 3.0, 3, 4, 160, 0, 0, 0, 0, *([0] * 32))
    p = _write(tmp_path, "v3.tfx", head + pts.tobytes())
    c = read_curves(p, units="m")
    np.testing.assert_allclose(c.points, pts[..., :3].reshape(-1, 3))


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(FormatError, match="cannot read '.xyz'"):
        read_curves(tmp_path / "a.xyz")
    with pytest.raises(FormatError, match="no such file"):
        read_curves(tmp_path / "a.data")
    with pytest.raises(FormatError, match="cannot write '.tfx'"):
        write_curves(tmp_path / "a.tfx", random_curves(np.random.default_rng(0), 2))
    with pytest.raises(FormatError, match="does not exist"):
        write_curves(tmp_path / "nope" / "a.ply", random_curves(np.random.default_rng(0), 2))


def test_bad_units(tmp_path):
    from prior import GroomfitError

    with pytest.raises(GroomfitError, match="unknown units"):
        write_curves(tmp_path / "a.ply", Curves(np.zeros((2, 3)), [2]), units="inch")


def test_hair_rejects_too_long_strands(tmp_path):
    c = Curves(np.zeros((70000, 3)), [70000])
    with pytest.raises(FormatError, match="at most 65536"):
        write_curves(tmp_path / "long.hair", c)


def test_usd_centimetres_still_read(tmp_path):
    good = tmp_path / "good.usda"
    write_curves(good, random_curves(np.random.default_rng(0), n=3))
    usda = good.read_text()
    assert "metersPerUnit = 1\n" in usda
    cm = usda.replace("metersPerUnit = 1\n", "metersPerUnit = 0.01\n").encode()
    np.testing.assert_array_equal(
        read_curves(_write(tmp_path, "cm.usda", cm)).points,
        read_curves(good).transformed(0.01).points,
    )


def test_ply_ascii_uchar_in_range_reads(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement strand 1\nproperty uchar vertex_count\nend_header\n"
        "0 0 0\n1 1 1\n2 2 2\n3\n"
    )
    assert read_curves(_write(tmp_path, "c.ply", text.encode()), "m").counts.tolist() == [3]


def test_binary_ply_property_less_element_is_skipped(tmp_path):
    p = tmp_path / "g.ply"
    c = random_curves(np.random.default_rng(3), n=4)
    write_curves(p, c)
    data = p.read_bytes().replace(b"end_header\n", b"element face 9\nend_header\n", 1)
    np.testing.assert_array_equal(read_curves(_write(tmp_path, "f.ply", data)).points, c.points)
