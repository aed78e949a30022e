"""Seeded mutations of valid groom files through ``groomfit convert``.

Every mutated file (truncations, byte flips, inserted or deleted bytes,
edited header numbers and words) must either fail with exit 2 and exactly
one line on stderr, or convert with exit 0 to a groom that reads back equal
to what the reader made of the mutated file. No traceback, no other exit
code, no warning, nothing else on stderr (C libraries' output included).
"""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest

from apps import cli
from prior.formats import alembic, read_curves, read_curves_with_units, write_curves
from prior.strands import Curves
from tests.conftest import random_curves

MUTANTS = 200  # per format
SLOW_MUTANTS = {".abc": 100, ".usdc": 100}
"""Fewer for the formats whose reads cost far more: each Alembic read runs in a
forked child (tens of ms in a big test process), and a few damaged .usdc files
take USD seconds to refuse (the first 100 of the same seeded sequence)."""
SPECIAL_INTS = [0, 1, 2, 3, -1, -2, 255, 256, 258, 65535, 65536, 2**31 - 1, -(2**31), 10**6]
SPECIAL_WORDS = [b"0", b"-1", b"258", b"abc", b"", b"nan", b"inf", b"-inf", b"1e39", b"3.5",
                 b"[]", b"(", b"[0]", b"end_header", b"float", b"uchar", b"list"]  # fmt: skip


def _curves() -> Curves:
    return random_curves(np.random.default_rng(0), n=5)


def _tfx() -> bytes:
    """A TressFX 4 file: 4 strands of 6 float4 vertices and their strand UVs."""
    c = random_curves(np.random.default_rng(0), n=4, ragged=False)
    pts = c.points.reshape(4, 25, 3)[:, :6].reshape(-1, 3)
    xyzw = np.concatenate([pts, np.ones((len(pts), 1), np.float32)], 1).astype("<f4")
    uv = c.root_uv.astype("<f4")
    head = struct.pack("<f7I32I", 4.0, 4, 6, 160, 160 + xyzw.nbytes, 0, 0, 0, *([0] * 32))
    return head + xyzw.tobytes() + uv.tobytes()


def _ascii_ply(c: Curves) -> bytes:
    head = [
        "ply", "format ascii 1.0", "comment groomfit units=cm",
        f"element vertex {len(c.points)}", "property float x", "property float y",
        "property float z", "property float width", f"element strand {len(c)}",
        "property uchar vertex_count", "property float root_u", "property float root_v",
        "property uchar guide", "end_header",
    ]  # fmt: skip
    rows = [
        f"{x:.6g} {y:.6g} {z:.6g} {w:.6g}" for (x, y, z), w in zip(c.points, c.widths, strict=True)
    ]
    rows += [
        f"{n} {u:.6g} {v:.6g} {int(g)}"
        for n, (u, v), g in zip(c.counts, c.root_uv, c.guide, strict=True)
    ]
    return ("\n".join(head + rows) + "\n").encode()


def valid_file(tmp_path, kind: str) -> tuple[str, bytes, int]:
    """File name, bytes and the length of the text header of one valid file."""
    if kind == ".tfx":
        return "g.tfx", _tfx(), 0
    if kind == "ascii.ply":
        data = _ascii_ply(_curves())
        return "g.ply", data, len(data)
    p = tmp_path / f"valid{kind}"
    write_curves(p, _curves(), units="cm")
    data = p.read_bytes()
    if kind == ".usda":
        return p.name, data, len(data)
    return p.name, data, data.find(b"end_header") + 11 if kind == ".ply" else 0


def mutate(rng: np.random.Generator, data: bytes, text_end: int) -> bytes:
    """One seeded mutation of ``data``; ``data[:text_end]`` is text (header words)."""
    b = bytearray(data)
    what = rng.integers(6) if text_end else rng.integers(4)
    if what == 0:  # truncation
        return bytes(b[: rng.integers(len(b))])
    if what == 1:  # 1-4 random bytes
        for i in rng.integers(len(b), size=rng.integers(1, 5)):
            b[i] = rng.integers(256)
        return bytes(b)
    if what == 2:  # a run of bytes inserted or deleted
        i, n = int(rng.integers(len(b))), int(rng.integers(1, 17))
        if rng.integers(2):
            return bytes(b[:i] + rng.integers(256, size=n, dtype=np.uint8).tobytes() + b[i:])
        return bytes(b[:i] + b[i + n :])
    if what == 3:  # a number field: a header slot, or anywhere
        limit = min(len(b) - 4, 160) if rng.integers(2) else len(b) - 4
        i = int(rng.integers(max(limit, 1)))
        b[i : i + 4] = struct.pack("<i", int(rng.choice(SPECIAL_INTS)))
        return bytes(b)
    words = list(re.finditer(rb"[^\s\[\](),=]+", bytes(b[:text_end])))
    w = words[rng.integers(len(words))]
    if what == 4:  # a header word replaced
        new = SPECIAL_WORDS[rng.integers(len(SPECIAL_WORDS))]
        return bytes(b[: w.start()] + new + b[w.end() :])
    lines = bytes(b[:text_end]).split(b"\n")  # a header line duplicated or dropped
    j = int(rng.integers(len(lines)))
    lines[j : j + 1] = [lines[j]] * int(rng.choice([0, 2]))
    return b"\n".join(lines) + bytes(b[text_end:])


def _same(a: Curves, b: Curves) -> bool:
    def eq(x, y):
        return (x is None and y is None) or (
            x is not None and y is not None and np.array_equal(x, y, equal_nan=False)
        )

    return all(eq(getattr(a, k), getattr(b, k)) for k in ("points", "counts", "widths", "root_uv", "guide"))  # fmt: skip


def check_mutant(capfd, path, out) -> str:
    """Convert one mutant; ``"refused"`` or ``"read"``, or an AssertionError."""
    capfd.readouterr()
    rc = cli.main(["convert", str(path), str(out)])
    err = capfd.readouterr().err.splitlines()  # warnings included: cli prints them
    if rc == 2:
        assert len(err) == 1 and err[0].startswith("groomfit convert: error: "), err
        return "refused"
    assert rc == 0 and err == [], (rc, err)
    assert _same(read_curves_with_units(path)[0], read_curves(out)), "convert changed the groom"
    return "read"


KINDS = [".data", ".hair", ".ply", "ascii.ply", ".usda", ".usdc",
         pytest.param(".abc", marks=pytest.mark.skipif(
             not alembic.available(), reason="alembic3d is not installed (the dev extra)")),
         ".tfx"]  # fmt: skip


@pytest.fixture
def one_parser(monkeypatch):
    """Build groomfit's parser once: building it is 9/10 of a small convert."""
    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)


@pytest.mark.parametrize("kind", KINDS)
def test_mutated_files_fail_in_one_line_or_convert_faithfully(tmp_path, capfd, one_parser, kind):
    name, data, text_end = valid_file(tmp_path, kind)
    seed = sum(kind.encode())  # one fixed seed per format
    rng = np.random.default_rng(seed)
    path, out = tmp_path / name, tmp_path / "out.ply"
    outcomes = {"refused": 0, "read": 0}
    mutants = SLOW_MUTANTS.get(kind, MUTANTS)
    for i in range(mutants):
        path.write_bytes(mutate(rng, data, text_end))
        out.unlink(missing_ok=True)
        try:
            outcomes[check_mutant(capfd, path, out)] += 1
        except BaseException as e:
            raise AssertionError(f"{kind} mutant {i} (seed {seed}): {type(e).__name__}: {e}") from e
    assert outcomes["refused"] >= mutants // 4, outcomes  # the mutations do damage
