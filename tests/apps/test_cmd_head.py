"""``groomfit head``: the template head mesh and its scalp roots as files, units,
a bad extension."""

import json

import numpy as np
import trimesh

from prior.formats.ply import read_elements
from prior.head import DENSE_RES, GUIDE_RES
from tests.apps.conftest import cli


def test_cli_head_writes_watertight_obj_and_scalp(tmp_path, capsys, head):
    out = tmp_path / "head.obj"
    assert cli("head", "-o", out, "--scalp", "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    mesh = trimesh.load(out, process=True, force="mesh")
    assert mesh.is_watertight and summary["watertight"]
    np.testing.assert_allclose(mesh.vertices, head.mesh.vertices, atol=1e-6)
    for res in (GUIDE_RES, DENSE_RES):
        scalp = head.scalp(res)
        name = f"{res[0]}x{res[1]}"
        assert summary[f"scalp_texels_{name}"] == scalp.num_roots
        els, comments = read_elements(tmp_path / f"head_scalp_{name}.ply")
        v = els["vertex"]
        assert "groomfit units=m" in comments and len(v) == scalp.num_roots
        pos = np.stack([v["x"], v["y"], v["z"]], -1)
        np.testing.assert_allclose(pos, scalp.positions[scalp.mask], atol=1e-7)
        np.testing.assert_array_equal(np.stack([v["row"], v["col"]], -1), np.argwhere(scalp.mask))


def test_cli_head_units_cm(tmp_path, head):
    out = tmp_path / "head_cm.ply"
    assert cli("head", "-o", out, "--units", "cm") == 0
    mesh = trimesh.load(out, force="mesh")
    np.testing.assert_allclose(mesh.vertices, head.mesh.vertices * 100, rtol=1e-6, atol=1e-5)


def test_cli_head_bad_extension(tmp_path, capsys):
    assert cli("head", "-o", tmp_path / "head.xyz") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown mesh extension" in err
