"""``groomfit convert``: damaged groom files and bad output paths fail with exit 2
and one line (issue 22, items 3 and 4: files once read wrong without a word or
ending in a traceback), a SIGTERM mid-write leaves no temporary, and real grooms
survive a conversion and back point for point. Seeded mutations of every format
are in test_cmd_convert_fuzz.py."""

from __future__ import annotations

import os
import re
import struct
import subprocess
import sys

import numpy as np
import pytest

from prior.formats import WRITE_EXTENSIONS, alembic, read_curves, write_curves
from tests.apps.conftest import cli
from tests.conftest import REPO, random_curves, run_cli

needs_alembic = pytest.mark.skipif(not alembic.available(), reason="alembic3d is not installed")
OUT_EXTENSIONS = [
    pytest.param(e, marks=needs_alembic) if e == ".abc" else e for e in WRITE_EXTENSIONS
]


def groomfit(capfd, *argv) -> tuple[int, list[str]]:
    """Exit code and stderr lines (C libraries' included) of ``groomfit ARGV``."""
    capfd.readouterr()
    rc = cli(*argv)
    return rc, capfd.readouterr().err.splitlines()


def assert_one_line_error(capfd, *argv, match: str) -> str:
    rc, err = groomfit(capfd, *argv)
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith(f"groomfit {argv[0]}: error: "), err
    assert re.search(match, err[0]), err[0]
    return err[0]


@pytest.fixture
def usda(tmp_path) -> str:
    """The text of a groomfit-written .usda groom of 3 strands with every primvar."""
    write_curves(tmp_path / "good.usda", random_curves(np.random.default_rng(0), n=3))
    return (tmp_path / "good.usda").read_text()


def _put(tmp_path, name: str, data: str | bytes):
    p = tmp_path / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    return p


# -- item 3: silent corruption --------------------------------------------------


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_usd_meters_per_unit_must_be_positive(tmp_path, capfd, usda, value):
    assert "metersPerUnit = 1\n" in usda
    bad = _put(
        tmp_path, "mpu.usda", usda.replace("metersPerUnit = 1\n", f"metersPerUnit = {value}\n")
    )
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.ply", match="metersPerUnit is")
    good = tmp_path / "good.usda"
    assert_one_line_error(capfd, "eval", "recon", bad, good, match="metersPerUnit is")
    assert not (tmp_path / "o.ply").exists()


def test_usd_zero_scale_transform(tmp_path, capfd, usda):
    text = usda.replace(
        'def BasisCurves "Strands"\n    {',
        'def BasisCurves "Strands"\n    {\n'
        "        float3 xformOp:scale = (0, 0, 0)\n"
        '        uniform token[] xformOpOrder = ["xformOp:scale"]',
    )
    assert text != usda
    bad = _put(tmp_path, "flat.usda", text)
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.ply", match="not invertible")


ASCII_PLY = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    "property float z\nelement strand 1\nproperty {count_type} vertex_count\nend_header\n"
    "0 0 0\n1 1 1\n2 2 2\n{count}\n"
)


@pytest.mark.parametrize(
    "count_type, count", [("uchar", 259), ("uchar", -1), ("int", 2.5), ("int", "nan")]
)
def test_ply_ascii_integers_must_fit_their_type(tmp_path, capfd, count_type, count):
    bad = _put(tmp_path, "c.ply", ASCII_PLY.format(count_type=count_type, count=count))
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.data", match="does not fit")


def test_ply_float_vertex_count_must_be_whole(tmp_path, capfd):
    bad = _put(tmp_path, "c.ply", ASCII_PLY.format(count_type="float", count=3.5))
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.data", match="not a whole number")


@pytest.mark.parametrize("ext", [".ply", ".hair"])
def test_unknown_units_note_is_refused(tmp_path, capfd, ext):
    p = tmp_path / f"g{ext}"
    write_curves(p, random_curves(np.random.default_rng(1), n=4), units="cm")
    data = p.read_bytes()
    assert b"groomfit units=cm" in data
    p.write_bytes(data.replace(b"groomfit units=cm", b"groomfit units=cx"))
    assert_one_line_error(capfd, "convert", p, tmp_path / "o.data", match="unknown units 'cx'")


# -- item 4: tracebacks on bad output paths -----------------------------------


@pytest.fixture
def groom(tmp_path):
    p = tmp_path / "in.data"
    write_curves(p, random_curves(np.random.default_rng(2), n=5, extras=False))
    return p


@pytest.mark.parametrize("ext", OUT_EXTENSIONS)
def test_convert_into_a_folder_path(tmp_path, capfd, groom, ext):
    target = tmp_path / f"taken{ext}"
    target.mkdir()
    assert_one_line_error(capfd, "convert", groom, target, match="is a folder")


@pytest.mark.parametrize("ext", OUT_EXTENSIONS)
def test_convert_below_a_file(tmp_path, capfd, groom, ext):
    assert_one_line_error(
        capfd, "convert", groom, groom / f"out{ext}", match="cannot make its folder"
    )


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs Linux's /proc")
@pytest.mark.parametrize("ext", OUT_EXTENSIONS)
def test_convert_into_an_unwritable_folder_proc(tmp_path, capfd, groom, ext):
    """/proc/self refuses new files even to root, so this runs in every test setup."""
    assert_one_line_error(
        capfd, "convert", groom, f"/proc/self/groomfit-test{ext}", match="cannot write"
    )


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder anyway")
@pytest.mark.parametrize("ext", OUT_EXTENSIONS)
def test_convert_into_a_read_only_folder(tmp_path, capfd, groom, ext):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        assert_one_line_error(capfd, "convert", groom, folder / f"o{ext}", match="cannot write")
    finally:
        folder.chmod(0o700)


# -- item 4: tracebacks on bad PLY headers and bodies -------------------------

PLY = ASCII_PLY.format(count_type="int", count=3)


@pytest.mark.parametrize(
    "old, new, match",
    [
        ("1 1 1", "1 x 1", "is not a number"),
        ("element vertex 3", "element vertex abc", "want 'element NAME COUNT'"),
        ("element vertex 3", "element vertex", "want 'element NAME COUNT'"),
        ("element vertex 3", "element vertex -3", "want 'element NAME COUNT'"),
        ("property float z", "property float", "want 'property TYPE NAME'"),
        ("format ascii 1.0", "format", "names no format"),
        ("end_header\n0 0 0\n1 1 1\n2 2 2\n3\n", "end_header", "not followed by a newline"),
        ("property float z", "property float y", "'y' of element 'vertex' is declared twice"),
        ("element strand 1", "element vertex 1", "element 'vertex' is declared twice"),
        ("vertex_count\nend_header\n0 0 0\n1 1 1\n2 2 2\n3\n",
         "vertex_count\nproperty float root_u\nend_header\n0 0 0\n1 1 1\n2 2 2\n3 0.5\n",
         "only one of root_u and root_v"),
        ("property float x", "property list uchar int x", "list property"),
        ("property float x", "property half x", "unknown PLY type"),
        ("format ascii 1.0", "format ascii 1.0\nproperty float w", "property before any element"),
    ],
)  # fmt: skip
def test_bad_ply_headers_and_bodies(tmp_path, capfd, old, new, match):
    assert old in PLY
    bad = _put(tmp_path, "bad.ply", PLY.replace(old, new))
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.data", match=match)


# -- item 4: tracebacks on bad USD counts and primvars ------------------------


@pytest.mark.parametrize("first", ["0", "-1"])
def test_usd_curve_vertex_counts_below_one(tmp_path, capfd, usda, first):
    m = re.search(r"curveVertexCounts = \[(\d+), (\d+),", usda)
    a, b = int(m.group(1)), int(m.group(2))
    # keep the sum right, so that only the count itself is wrong
    fixed = f"curveVertexCounts = [{first}, {a + b - int(first)},"
    bad = _put(tmp_path, "cvc.usda", usda.replace(m.group(0), fixed))
    assert_one_line_error(
        capfd, "convert", bad, tmp_path / "o.ply", match=f"a curve has {first} vertices"
    )


@pytest.mark.parametrize(
    "pattern, repl, match",
    [
        (r"(groom_root_uv = \[\([^)]*\)), ", r"\1, (0.5, 0.5), ", r"root_uv has shape \(4, 2\)"),
        (r"(groom_root_uv = \[\([^)]*\)), \([^)]*\)", r"\1", r"root_uv has shape \(2, 2\)"),
        (r"groom_guide = \[", "groom_guide = [1, ", r"guide has shape \(4,\)"),
        (r"groom_guide = \[\d, ", "groom_guide = [", r"guide has shape \(2,\)"),
    ],
)
def test_usd_primvars_of_the_wrong_length(tmp_path, capfd, usda, pattern, repl, match):
    text = re.sub(pattern, repl, usda, count=1)
    assert text != usda
    bad = _put(tmp_path, "pv.usda", text)
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.ply", match=match)


# -- other readers: counts bounded before anything is allocated ---------------


def test_hair_without_segments_and_a_huge_hair_count(tmp_path, capfd):
    head = struct.pack("<4s4If f3f88s", b"HAIR", 2**31, 2, 2, 0, 1.0, 0, 0, 0, 0, b"")
    bad = _put(tmp_path, "huge.hair", head + b"\0" * 24)
    assert_one_line_error(capfd, "convert", bad, tmp_path / "o.ply", match="2147483648 hairs")


# -- a killed convert, a damaged file in a fresh process, real grooms -----------


def test_sigterm_during_a_write_leaves_no_temporary(tmp_path):
    src, dst = tmp_path / "in.data", tmp_path / "out.data"
    write_curves(src, random_curves(np.random.default_rng(0), n=4, extras=False))
    code = (
        "import contextlib, os, signal, sys\n"
        "import prior.formats.common as c\n"
        "real = c.atomic_output\n"
        "@contextlib.contextmanager\n"
        "def terminated(path):\n"
        "    with real(path) as tmp:\n"
        "        yield tmp\n"
        "        os.kill(os.getpid(), signal.SIGTERM)  # written, not yet in place\n"
        "c.atomic_output = terminated\n"
        "from apps.cli import main\n"
        "sys.exit(main(['convert', sys.argv[1], sys.argv[2]]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code, str(src), str(dst)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 143 and "terminated" in done.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["in.data"]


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
