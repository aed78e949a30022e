"""What every training run shares: the step loop, named-dict checkpoints with
``--resume``, CSV/JSON logs, a loss-curve PNG, Adam with plateau decay (paper
Sec. 4.1: lr 1e-3, x0.1 when the loss stops improving, stop at 1e-6) or with
x0.1 drops at fixed steps (``decay_at``), and multi-process training under
``torchrun`` (DDP; gloo on CPU, NCCL on GPUs).

The plateau schedule follows a noisy held-out error, so where it drops the
rate depends on that noise; fixed drops and a step budget (``max_steps``
with no ``max_minutes``) make a rerun take the same path on any machine.

Only rank 0 writes files. Checkpoints are plain dicts of tensors and numbers
loaded with ``weights_only=True``; shipped weights are safetensors
(:func:`save_weights`).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import save_file
from tqdm import tqdm

from prior import GroomfitError


@dataclass
class LoopConfig:
    lr: float = 1e-3
    min_lr: float = 1e-6  # training stops when the plateau schedule goes below this
    plateau_patience: int = 4  # evaluations without improvement before lr x 0.1
    decay_at: tuple[int, ...] = ()  # steps where lr x 0.1; replaces the plateau schedule
    max_steps: int = 20000
    max_minutes: float = 0.0  # wall-clock budget; 0 = none
    eval_every: int = 250
    checkpoint_every: int = 500
    seed: int = 0

    def __post_init__(self) -> None:
        # checked here, before a run loads its data
        steps = list(self.decay_at)
        if steps != sorted(set(steps)) or any(s <= 0 for s in steps):
            raise GroomfitError(f"decay steps must be increasing and positive, got {steps}")


def distributed() -> tuple[int, int]:
    """(rank, world size), initialising the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        backend = (
            "nccl"
            if torch.cuda.is_available() and os.environ.get("GROOMFIT_DDP_BACKEND") != "gloo"
            else "gloo"
        )
        dist.init_process_group(backend)
    return (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)


def all_reduce_mean(value: float) -> float:
    if not dist.is_initialized():
        return value
    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t.item()) / dist.get_world_size()


def _atomic_torch_save(obj: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_weights(model: torch.nn.Module, path: Path, metadata: dict) -> str:
    """Write the model's state as safetensors with JSON ``metadata``; returns the sha256."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={"groomfit": json.dumps(metadata, sort_keys=True)})
    os.replace(tmp, path)
    return sha256(path)


def plot_losses(history: list[dict], path: Path, keys: tuple[str, ...]) -> None:
    """A small log-scale loss-curve PNG drawn with OpenCV."""
    w, h, m = 720, 400, 50
    img = np.full((h, w, 3), 255, np.uint8)
    steps = np.array([r["step"] for r in history], dtype=np.float64)
    if len(steps) < 2:
        return
    colours = [(200, 60, 40), (40, 120, 200), (40, 160, 60), (150, 60, 160), (20, 20, 20)]
    series = [(k, np.array([r.get(k, np.nan) for r in history], dtype=np.float64)) for k in keys]
    vals = np.concatenate([v[np.isfinite(v) & (v > 0)] for _, v in series] or [np.ones(1)])
    lo, hi = np.log10(vals.min()), np.log10(vals.max()) + 1e-9
    cv2.rectangle(img, (m, m // 2), (w - m // 2, h - m), (180, 180, 180), 1)
    for i, (k, v) in enumerate(series):
        ok = np.isfinite(v) & (v > 0)
        x = m + (steps[ok] - steps.min()) / max(np.ptp(steps), 1) * (w - 1.5 * m)
        y = (h - m) - (np.log10(v[ok]) - lo) / (hi - lo) * (h - 1.5 * m)
        pts = np.stack([x, y], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, colours[i % len(colours)], 2, cv2.LINE_AA)
        cv2.putText(
            img,
            k,
            (m + 10 + 150 * i, 20),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            colours[i % len(colours)],
            1,
        )
    cv2.putText(img, f"10^{lo:.1f}", (2, h - m), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(img, f"10^{hi:.1f}", (2, m // 2 + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(
        img,
        f"step {int(steps.max())}",
        (w - 150, h - 15),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
    )
    cv2.imwrite(str(path), img)


def run_loop(
    model: torch.nn.Module,
    train_step: Callable[[torch.nn.Module, int], dict[str, torch.Tensor]],
    evaluate: Callable[[torch.nn.Module], dict[str, float]],
    out_dir: Path,
    loop: LoopConfig,
    kind: str,
    config: dict,
    resume: bool = False,
    plot_keys: tuple[str, ...] = ("total", "val"),
) -> dict:
    """Train ``model`` until the schedule or the budget ends.

    Args:
        train_step: ``(model, step) -> losses``; ``losses["total"]`` is
            back-propagated. It draws its own (rank-sharded) batch.
        evaluate: ``model -> metrics`` on held-out data; ``metrics["val"]``
            drives the plateau schedule and picks the best model.
        out_dir: gets ``checkpoint.pt`` (latest, resumable), ``best.pt``,
            ``log.csv``, ``log.json`` and ``loss.png``.
        kind, config: stored in checkpoints and checked on resume.

    Returns:
        ``{"step", "best_val", "best_metrics", "history", "seconds"}``.
    """
    rank, world = distributed()
    out_dir.mkdir(parents=True, exist_ok=True)
    ddp = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    opt = torch.optim.Adam(model.parameters(), lr=loop.lr)
    fixed = bool(loop.decay_at)
    sched = (
        torch.optim.lr_scheduler.MultiStepLR(opt, list(loop.decay_at), gamma=0.1)
        if fixed
        else torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, factor=0.1, patience=loop.plateau_patience
        )
    )
    state = {"step": 0, "best_val": math.inf, "best_metrics": {}, "history": [], "seconds": 0.0}
    ckpt = out_dir / "checkpoint.pt"
    if resume:
        if not ckpt.exists():
            raise GroomfitError(f"{ckpt}: nothing to resume (no checkpoint yet)")
        saved = torch.load(ckpt, weights_only=True, map_location="cpu")
        same = {k: v for k, v in config.items() if k != "loop"}  # budgets may grow on resume
        if (
            saved.get("kind") != kind
            or {k: v for k, v in saved.get("config", {}).items() if k != "loop"} != same
        ):
            raise GroomfitError(
                f"{ckpt}: was made by another kind or configuration of run; use a new -o"
            )
        saved_decay = tuple(saved["config"].get("loop", {}).get("decay_at", ()))
        if saved_decay != tuple(loop.decay_at):
            raise GroomfitError(
                f"{ckpt}: was trained with lr drops at {list(saved_decay) or 'plateaus'}, "
                f"not {list(loop.decay_at) or 'plateaus'}; keep the schedule or use a new -o"
            )
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        sched.load_state_dict(saved["scheduler"])
        state = {k: saved[k] for k in state}
    elif ckpt.exists():
        raise GroomfitError(
            f"{out_dir} already holds a run; pass --resume to continue it or choose a new -o"
        )

    def save(path: Path) -> None:
        if rank == 0:
            payload = {"kind": kind, "config": config, "model": model.state_dict(),
                       "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), **state}  # fmt: skip
            _atomic_torch_save(payload, path)

    start = time.perf_counter() - state["seconds"]
    bar = tqdm(total=loop.max_steps, initial=state["step"], desc=kind, unit="step",
               disable=rank != 0, file=sys.stderr)  # fmt: skip
    running: dict[str, float] = {}
    while state["step"] < loop.max_steps:
        model.train()
        losses = train_step(ddp, state["step"])
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        state["step"] += 1
        if fixed:
            sched.step()
        for k, v in losses.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        bar.update()
        elapsed = time.perf_counter() - start
        out_of_time = loop.max_minutes > 0 and elapsed > 60 * loop.max_minutes
        if state["step"] % loop.eval_every == 0 or out_of_time or state["step"] == loop.max_steps:
            model.eval()
            with torch.no_grad():
                metrics = evaluate(model)
            metrics = {k: all_reduce_mean(v) for k, v in metrics.items()}
            n = state["step"] - (state["history"][-1]["step"] if state["history"] else 0)
            row = {
                "step": state["step"],
                "seconds": round(elapsed, 1),
                "lr": opt.param_groups[0]["lr"],
            }
            row |= {k: all_reduce_mean(v / max(n, 1)) for k, v in running.items()}
            row |= metrics
            running = {}
            state["history"].append(row)
            state["seconds"] = elapsed
            if not fixed:
                sched.step(metrics["val"])
            if metrics["val"] < state["best_val"]:
                state["best_val"], state["best_metrics"] = metrics["val"], metrics
                save(out_dir / "best.pt")
            bar.set_postfix({k: f"{v:.3g}" for k, v in metrics.items()})
            if rank == 0:
                _write_logs(out_dir, state["history"], plot_keys)
            save(ckpt)
            if opt.param_groups[0]["lr"] < loop.min_lr or out_of_time:
                break
        elif state["step"] % loop.checkpoint_every == 0:
            state["seconds"] = elapsed
            save(ckpt)
    bar.close()
    state["seconds"] = time.perf_counter() - start
    save(ckpt)
    if dist.is_initialized():
        dist.barrier()
    return state


def _write_logs(out_dir: Path, history: list[dict], plot_keys) -> None:
    keys = sorted(
        {k for r in history for k in r}, key=lambda k: (k not in ("step", "seconds", "lr"), k)
    )
    with open(out_dir / "log.csv.tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(history)
    os.replace(out_dir / "log.csv.tmp", out_dir / "log.csv")
    (out_dir / "log.json").write_text(json.dumps(history, indent=1))
    plot_losses(history, out_dir / "loss.png", plot_keys)


def load_best(model: torch.nn.Module, out_dir: Path) -> dict:
    """Load ``best.pt`` (else the latest checkpoint) into ``model``; returns the checkpoint."""
    path = out_dir / "best.pt" if (out_dir / "best.pt").exists() else out_dir / "checkpoint.pt"
    saved = torch.load(path, weights_only=True, map_location="cpu")
    model.load_state_dict(saved["model"])
    return saved


def step_seed(seed: int, step: int, rank: int) -> int:
    """Seed of the random draws of one training step on one process."""
    return (seed * 1_000_003 + step) * 64 + rank


class BatchSchedule:
    """Shuffled index batches over ``range(n)``, sharded by rank, as a pure
    function of the step: a resumed run sees exactly the batches it would
    have seen."""

    def __init__(self, n: int, batch: int, seed: int, rank: int = 0, world: int = 1) -> None:
        if n < batch * world:
            raise GroomfitError(
                f"{n} training samples are fewer than one batch of {batch} per process"
            )
        self.n, self.batch, self.seed, self.rank, self.world = n, batch, seed, rank, world
        self.per_epoch = (n // world) // batch
        self._epoch, self._perm = -1, None

    def __call__(self, step: int) -> np.ndarray:
        epoch, i = divmod(step, self.per_epoch)
        if epoch != self._epoch:
            self._perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)[
                self.rank :: self.world
            ]
            self._epoch = epoch
        return self._perm[i * self.batch : (i + 1) * self.batch]
