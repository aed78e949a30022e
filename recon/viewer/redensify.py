"""Re-densify a run's fitted guides with other refinement settings: the
viewer's Refine panel, and its export.

A run keeps its fitted guide codes (``codes.safetensors``) and the settings
it densified them with (``checkpoints/state.json``). :class:`Redensify`
decodes the codes once and densifies them again with other wisps,
stickiness and noise (stage 4, as ``groomfit densify CODES`` does; seconds).
Stages 5, 5b and 5c, the dense fit to the photos, the growth through the line
field and the fit into the masks and carving by them, are not rerun: an edited groom is the
fitted guides densified, and :data:`NOTE` says so where the user edits it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from prior import GroomfitError

__all__ = ["NOTE", "Redensify", "RefineSettings"]

NOTE = ("Re-densified from the fitted guides (stage 4); the dense fit, the growth "
        "through the line field and the fit into the masks (stages 5, 5b, 5c) are not "
        "rerun.")  # fmt: skip


@dataclass(frozen=True)
class RefineSettings:
    """What the Refine panel changes (:class:`prior.refine.RefineConfig`'s names)."""

    wisps: int
    stickiness: float
    noise: float


@dataclass
class Redensify:
    """A run's fitted guides, ready to be densified again.

    Attributes:
        run_dir: the run folder.
        densify: the run's :class:`recon.config.DensifyConfig` (its
            ``checkpoints/state.json``; the defaults when the run's
            checkpoints were deleted).
        align: the run's :class:`recon.align.HeadAlignment`.
        export_frame: the frame of the run's groom files (``capture`` or ``head``).
    """

    run_dir: Path
    densify: object
    align: object
    export_frame: str = "capture"
    _guides: tuple | None = field(default=None, repr=False)

    @classmethod
    def of_run(cls, run_dir, align, export_frame: str = "capture") -> Redensify | None:
        """The run's :class:`Redensify`, or None when it has no ``codes.safetensors``."""
        from prior.refine import RefineConfig
        from recon.config import DensifyConfig

        run_dir = Path(run_dir)
        if not (run_dir / "codes.safetensors").is_file():
            return None
        densify = DensifyConfig()
        try:
            saved = json.loads((run_dir / "checkpoints" / "state.json").read_text())["config"]
            d = saved["densify"]
            refine = RefineConfig(**{**d["refine"], "resolution": tuple(d["refine"]["resolution"])})
            # a run from before the detail was kept blended whole strands
            densify = DensifyConfig(upsample=d["upsample"], upsample_frame=d["upsample_frame"],
                                    detail_sigma=d.get("detail_sigma", 0.0),
                                    refine=refine).validate()  # fmt: skip
        except (OSError, ValueError, KeyError, TypeError, GroomfitError):
            pass  # checkpoints deleted or from another version: the default settings
        return cls(run_dir, densify, align, export_frame)

    @property
    def settings(self) -> RefineSettings:
        """The run's own refinement settings."""
        r = self.densify.refine
        return RefineSettings(r.wisps, r.stickiness, r.noise)

    def guides(self):
        """``(prior, guides (T, 100, 3), present (T,))``: the decoded codes
        (template frame), read once."""
        if self._guides is None:
            import torch

            from prior.model import read_codes
            from prior.registry import load_prior

            codes, meta = read_codes(self.run_dir / "codes.safetensors")
            prior = load_prior(meta["prior"])  # the prior that fitted them
            with torch.no_grad():
                decoded = prior.decode_codes(codes)
            self._guides = prior, decoded.strands[0], decoded.present[0]
        return self._guides

    def __call__(self, settings: RefineSettings, progress=None) -> np.ndarray:
        """The dense groom ``(N, 100, 3)`` float32 (capture frame, metres) of
        the fitted guides refined with ``settings``.

        Args:
            progress: called with a line of text after each refinement step.

        Raises:
            GroomfitError: a setting out of range.
        """
        import torch

        refine = replace(self.densify.refine, **asdict(settings)).validate()
        prior, guides, present = self.guides()
        t0 = time.perf_counter()

        def step(stage: str, seconds: float, n: int) -> None:
            if progress:
                progress(f"{stage}: {n} strands ({time.perf_counter() - t0:.0f} s)")

        with torch.no_grad():
            dense, _ = prior.densify(guides, present, method=self.densify.upsample,
                                     frame=self.densify.upsample_frame,
                                     detail_sigma=self.densify.detail_sigma, refine=refine,
                                     progress=step)  # fmt: skip
        return self.align.to_capture(dense.points.numpy()).astype(np.float32)

    def export(self, strands: np.ndarray, path) -> Path:
        """Write ``strands (N, L, 3)`` (capture frame) to ``path`` in the run's
        export frame; a relative path is taken in the run folder.

        Raises:
            GroomfitError: an extension no writer knows, or one of the run's
            own files (the viewer never changes them).
        """
        from prior.formats import WRITE_EXTENSIONS, write_curves
        from prior.strands import Curves
        from recon.run_folder import MANIFEST

        path = Path(path).expanduser()
        if not path.is_absolute():
            path = self.run_dir / path
        if path.suffix.lower() not in WRITE_EXTENSIONS:
            raise GroomfitError(f"{path.name}: cannot write '{path.suffix or 'no extension'}' "
                                f"files; use one of {', '.join(WRITE_EXTENSIONS)}")  # fmt: skip
        try:
            own = json.loads((self.run_dir / MANIFEST).read_text())["outputs"]
        except (OSError, ValueError, KeyError):
            own = ["groom.data", "groom.usd", "groom.abc", "guides.usd"]
        if path.resolve().parent == self.run_dir.resolve() and path.name in own:
            raise GroomfitError(f"{path.name} is the run's own file; export under another name")
        points = np.asarray(strands, np.float64)
        if self.export_frame == "head":
            points = self.align.to_template(points.reshape(-1, 3)).reshape(points.shape)
        path.parent.mkdir(parents=True, exist_ok=True)
        n, length, _ = points.shape
        write_curves(path, Curves(points.reshape(-1, 3).astype(np.float32), np.full(n, length)))
        return path
