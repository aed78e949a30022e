"""The optimiser of the fit and its checkpoints: a run can be killed and resumed.

``OUT/checkpoints/`` holds ``state.json`` (progress, config, loss histories,
stage times) and one safetensors file per optimisation stage (parameters,
step, learning rate and Adam's moments). :class:`RunState` is the run's view
of both, :func:`optimise` the Adam loop that checkpoints into it; a resumed
loop continues bit-identically (with deterministic torch algorithms on).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from prior import GroomfitError
from prior.formats.common import atomic_output, write_bytes_atomic

__all__ = ["CHECKPOINT_VERSION", "Checkpoints", "RunState", "optimise"]

CHECKPOINT_VERSION = 4  # 3: the config as nested parts (recon.config); 4: the geometry stage

LossFn = Callable[[torch.Tensor, int], tuple[torch.Tensor, dict]]
"""``loss_fn(param, step) -> (loss, terms)``."""


class Checkpoints:
    """``OUT/checkpoints/state.json`` plus one safetensors file per stage."""

    def __init__(self, out: Path) -> None:
        self.dir = Path(out) / "checkpoints"
        self.state_path = self.dir / "state.json"

    def exists(self) -> bool:
        return self.state_path.is_file()

    def load_state(self) -> dict:
        try:
            state = json.loads(self.state_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise GroomfitError(f"{self.state_path}: unreadable checkpoint ({e})") from None
        if state.get("version") != CHECKPOINT_VERSION:
            raise GroomfitError(f"{self.state_path}: checkpoint of another groomfit version")
        return state

    def save_state(self, state: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(self.state_path, [(json.dumps(state, indent=1) + "\n").encode()])

    def save_tensors(self, name: str, tensors: dict[str, torch.Tensor]) -> None:
        from safetensors.torch import save_file

        self.dir.mkdir(parents=True, exist_ok=True)
        with atomic_output(self.dir / f"{name}.safetensors") as tmp:
            save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))

    def load_tensors(
        self, name: str, expect: dict[str, tuple[int, ...]] | None = None
    ) -> dict[str, torch.Tensor] | None:
        """The tensors saved as ``name`` (None when there are none); ``expect``
        names tensors that must be there, finite, with these shapes (-1: any
        size). A damaged file is a one-line error that says how to start over."""
        from safetensors.torch import load_file

        path = self.dir / f"{name}.safetensors"
        if not path.is_file():
            return None
        try:
            tensors = load_file(str(path))
        except Exception as e:  # safetensors raises its own error types on bad bytes
            raise GroomfitError(
                f"{path}: damaged checkpoint ({e}); rerun with --overwrite"
            ) from None
        for key, shape in (expect or {}).items():
            t = tensors.get(key)
            fits = t is not None and t.ndim == len(shape)
            fits = fits and all(s in (-1, n) for s, n in zip(shape, t.shape, strict=True))
            if not fits or not torch.isfinite(t).all():
                raise GroomfitError(
                    f"{path}: damaged checkpoint ({key} missing, of another shape or not "
                    "finite); rerun with --overwrite"
                )
        return tensors

    def remove(self, name: str) -> None:
        (self.dir / f"{name}.safetensors").unlink(missing_ok=True)


class RunState:
    """The checkpointed state of one run and how it reports.

    Args:
        out: the run folder.
        state: the ``state.json`` dict (``config``, ``done``, ``history``,
            ``seconds``, ``stage``, ``step``, plus what stages record).
        progress: print stage lines and progress bars on stderr.
        on_step: called as ``on_step(stage, step)`` before every optimisation
            step (tests interrupt a run with it).
    """

    def __init__(
        self,
        out: Path,
        state: dict,
        progress: bool = False,
        on_step: Callable[[str, int], None] | None = None,
    ) -> None:
        self.ckpt = Checkpoints(out)
        self.state, self.progress, self.on_step = state, progress, on_step

    def done(self, stage: str) -> bool:
        return stage in self.state["done"]

    def save(self) -> None:
        self.ckpt.save_state(self.state)

    def log(self, line: str) -> None:
        if self.progress:
            print(line, file=sys.stderr, flush=True)

    def finish(self, stage: str, t0: float, skipped: str = "", **extra) -> None:
        """Mark ``stage`` done (its seconds since ``t0`` added once), record
        ``extra`` in the state, save it and log the stage line."""
        if stage not in self.state["done"]:  # a resumed, finished stage keeps its time
            seconds = self.state["seconds"].get(stage, 0.0) + time.perf_counter() - t0
            self.state["seconds"][stage] = round(seconds, 3)
            self.state["done"].append(stage)
        self.state.update(extra)
        self.save()
        if skipped:
            self.log(f"[{stage}] skipped ({skipped})")
        else:
            self.log(f"[{stage}] done in {self.state['seconds'][stage]:.1f} s")


def _adam_tensors(opt: torch.optim.Adam, param: torch.Tensor) -> dict[str, torch.Tensor]:
    st = opt.state.get(param, {})
    if not st:
        return {}
    return {
        "adam_step": st["step"].reshape(1).float(),
        "adam_m": st["exp_avg"],
        "adam_v": st["exp_avg_sq"],
    }


def _restore_adam(opt: torch.optim.Adam, param: torch.Tensor, saved: dict) -> None:
    if "adam_m" in saved:
        opt.state[param] = {
            "step": saved["adam_step"].reshape(()).to(torch.float32),
            "exp_avg": saved["adam_m"].to(param.device),
            "exp_avg_sq": saved["adam_v"].to(param.device),
        }


def optimise(
    name: str,
    param: torch.Tensor,
    loss_fn: LossFn,
    steps: int,
    lr: float,
    run: RunState,
    decay: bool = False,
) -> torch.Tensor:
    """Adam on ``param`` for ``steps`` steps of ``loss_fn(param, step)``.

    Checkpoints every ``config.run.checkpoint_every`` steps (and at the end)
    as ``name`` in ``run`` and resumes from there; the loss history goes to
    ``run.state["history"][name]``. A non-finite loss, gradient or parameter
    reverts the step and halves the learning rate (six in a row raise).
    ``decay``: the learning rate follows a cosine from ``lr`` to 0 over the
    steps (stochastic losses: the last steps average the noise out).

    Returns:
        the optimised parameter, detached, same shape as ``param``.
    """
    from tqdm import tqdm

    every = run.state["config"]["run"]["checkpoint_every"]
    param = param.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([param], lr=lr)
    start = 0
    shape = tuple(param.shape)
    saved = run.ckpt.load_tensors(name, {"param": shape, "step": (1,), "lr": (1,)})
    if saved is not None and "adam_m" in saved:
        saved = run.ckpt.load_tensors(name, {"adam_m": shape, "adam_v": shape, "adam_step": (1,)})
    hist = run.state["history"].setdefault(name, [])
    if saved is not None:
        with torch.no_grad():
            param.copy_(saved["param"].to(param.device))
        _restore_adam(opt, param, saved)
        start = int(saved["step"].item())
        for group in opt.param_groups:
            group["lr"] = float(saved["lr"].item())
        del hist[start:]
    bad = 0
    base = opt.param_groups[0]["lr"]  # halved on a non-finite step; the schedule scales it
    bar = tqdm(total=steps, initial=start, desc=name, unit="step", disable=not run.progress)
    for step in range(start, steps):
        if run.on_step is not None:
            run.on_step(name, step)
        for group in opt.param_groups:
            group["lr"] = base * (0.5 * (1.0 + math.cos(math.pi * step / steps)) if decay else 1.0)
        last = param.detach().clone()
        opt.zero_grad(set_to_none=True)
        loss, _ = loss_fn(param, step)
        ok = bool(torch.isfinite(loss))
        if ok:
            loss.backward()
            ok = param.grad is not None and bool(torch.isfinite(param.grad).all())
        if ok:
            opt.step()
            ok = bool(torch.isfinite(param).all())
        if not ok:
            bad += 1
            with torch.no_grad():
                param.copy_(last)
            base *= 0.5
            if bad > 5:
                raise GroomfitError(
                    f"stage {name}: the loss keeps turning NaN/inf; check the capture"
                )
        hist.append(round(float(loss.detach()), 6))
        bar.update(1)
        bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
        if (step + 1) % every == 0 or step + 1 == steps:
            tensors = {
                "param": param,
                "step": torch.tensor([step + 1]),
                "lr": torch.tensor([base], dtype=torch.float64),
            }
            run.ckpt.save_tensors(name, {**tensors, **_adam_tensors(opt, param)})
            run.state["stage"], run.state["step"] = name, step + 1
            run.save()
    bar.close()
    return param.detach()
