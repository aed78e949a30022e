"""prior.formats.common.atomic_output: modes, folders, killed writers."""

from __future__ import annotations

import os
import signal
import socket
import stat
import subprocess
import sys

import numpy as np
import pytest

from prior.formats import read_curves, write_curves
from prior.formats.common import FormatError, atomic_output
from prior.strands import Curves
from tests.conftest import REPO


def _curves() -> Curves:
    rng = np.random.default_rng(0)
    return Curves(rng.normal(size=(20, 3)).astype(np.float32), np.full(4, 5))


@pytest.fixture
def umask():
    def set_mask(mask: int) -> None:
        os.umask(mask)

    old = os.umask(0o022)
    yield set_mask
    os.umask(old)


@pytest.mark.parametrize("ext", [".data", ".hair", ".ply", ".usda", ".usdc"])
def test_a_new_file_gets_the_umask_mode(tmp_path, umask, ext):
    umask(0o002)
    write_curves(tmp_path / f"a{ext}", _curves())
    assert stat.S_IMODE(os.stat(tmp_path / f"a{ext}").st_mode) == 0o664
    umask(0o077)
    write_curves(tmp_path / f"b{ext}", _curves())
    assert stat.S_IMODE(os.stat(tmp_path / f"b{ext}").st_mode) == 0o600


def test_a_replaced_file_keeps_its_mode(tmp_path, umask):
    umask(0o077)
    path = tmp_path / "shared.data"
    write_curves(path, _curves())
    os.chmod(path, 0o664)
    write_curves(path, read_curves(path))  # as `groomfit convert f.data f.data`
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o664
    assert [p.name for p in tmp_path.iterdir()] == ["shared.data"]


def test_bad_targets_are_one_line(tmp_path):
    (tmp_path / "d.data").mkdir()
    with pytest.raises(FormatError, match="is a folder"):
        write_curves(tmp_path / "d.data", _curves())
    with pytest.raises(FormatError, match="does not exist"):
        write_curves(tmp_path / "missing" / "x.data", _curves())
    if os.geteuid() != 0:  # root writes into read-only folders
        ro = tmp_path / "ro"
        ro.mkdir()
        os.chmod(ro, 0o555)
        with pytest.raises(FormatError, match="cannot write"):
            write_curves(ro / "x.data", _curves())


def test_an_error_leaves_the_target_and_no_temporary(tmp_path):
    path = tmp_path / "x.data"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer failed")
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["x.data"]


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path):
    path = tmp_path / "g.data"
    code = (
        "import os, signal, sys\n"
        "from prior.formats.common import atomic_output\n"
        "with atomic_output(sys.argv[1]) as tmp:\n"
        "    tmp.write_bytes(b'partial')\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    done = subprocess.run([sys.executable, "-c", code, str(path)], cwd=REPO, timeout=120)
    assert done.returncode == -signal.SIGKILL
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".g.data.")  # what SIGKILL leaves
    # a live writer's temporary (this process's) is not touched
    live = tmp_path / f".g.data.{socket.gethostname()}-{os.getpid()}-0123abcd.data"
    live.write_bytes(b"in progress")
    write_curves(path, _curves())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["g.data", live.name])
