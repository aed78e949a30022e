"""The output folder of a reconstruction: a run owns only what it wrote.

``OUT/groomfit-run.json`` (the manifest) lists every output name a run has
written or is about to write (each is claimed before it is written, so a kill
mid-write still leaves it listed). A fresh start removes the listed names and
nothing else. A folder that holds files but no run is refused unless the user
passes ``--overwrite``; even then a folder of someone else's called like one of
the run's own folders (``checkpoints/``, ``orient/``, ``report/``) is refused,
since the run would write into it and later remove it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from prior import GroomfitError
from prior.formats.common import write_bytes_atomic

__all__ = ["MANIFEST", "OUTPUTS", "RunFolder"]

MANIFEST = "groomfit-run.json"

OUTPUTS = (
    "checkpoints", "orient", "report", "geometry", "head_transform.json", "groom.data", "groom.usd",
    "groom.abc", "guides.usd", "codes.safetensors", "metrics.json", "report.html", "demo.json",
    "summary.json",
)  # fmt: skip
"""Every name a run may write in its folder (the folders first)."""

_FOLDERS = ("checkpoints", "orient", "report", "geometry")


class RunFolder:
    """The run folder ``path`` and its manifest."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.manifest = self.path / MANIFEST

    def holds_run(self) -> bool:
        """A manifest, or the checkpoint of a run from before manifests."""
        return self.manifest.is_file() or (self.path / "checkpoints" / "state.json").is_file()

    def listed(self) -> list[str]:
        """The output names this folder's run wrote."""
        if self.manifest.is_file():
            try:
                names = json.loads(self.manifest.read_text())["outputs"]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise GroomfitError(f"{self.manifest}: unreadable run manifest ({e})") from None
            if not isinstance(names, list) or not all(n in OUTPUTS for n in names):
                raise GroomfitError(f"{self.manifest}: not a groomfit run manifest")
            return names
        if self.holds_run():  # a run from before manifests wrote only OUTPUTS
            return [n for n in OUTPUTS if (self.path / n).exists()]
        return []

    def check_writable(self, overwrite: bool) -> None:
        """Raise unless a run may start here (see the module docstring)."""
        if self.holds_run() or not self.path.is_dir() or not any(self.path.iterdir()):
            return
        if not overwrite:
            raise GroomfitError(
                f"{self.path} is not empty and holds no groomfit run; choose an empty or new "
                "folder, or pass --overwrite to write into it (only the run's own files are "
                "ever removed)"
            )
        for name in _FOLDERS:
            if (self.path / name).exists():
                raise GroomfitError(
                    f"{self.path / name} exists and is not a groomfit run's; move it or choose "
                    "another output folder"
                )

    def clear(self) -> None:
        """Remove the listed outputs and start an empty manifest."""
        for name in self.listed():
            p = self.path / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
        self._write([])

    def claim(self, *names: str) -> None:
        """List ``names`` (of :data:`OUTPUTS`) as this run's, before they are written."""
        unknown = [n for n in names if n not in OUTPUTS]
        if unknown:
            raise ValueError(f"not run outputs: {unknown}")
        listed = self.listed()
        new = [n for n in names if n not in listed]
        if new:
            self._write(listed + new)

    def _write(self, names: list[str]) -> None:
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise GroomfitError(
                f"{self.path}: cannot make the output folder ({e.strerror})"
            ) from None
        write_bytes_atomic(
            self.manifest, [(json.dumps({"outputs": names}, indent=1) + "\n").encode()]
        )
