"""The training harness every stage reuses: optimiser, EMA, warm-up, AMP, DDP, checkpoints, resume.

A stage (``stage_vqvae.py``, ``stage_align.py``, ``stage_teacher.py`` ...) supplies
:class:`Stage`'s four parts — ``build_loader``, ``train_step``, ``evaluate``,
``save_checkpoint`` — plus ``build_model``; :func:`fit` runs the loop. A stage whose objective
changes with the step (the student's two phases) may also define ``begin_step(step)``, called
with the 0-based optimiser step before each training step (also after a resume).

Resume is exact: a checkpoint holds the model, EMA, optimiser and scheduler states, the step,
and the torch RNG states (the codebook library draws from torch's global generator for
k-means init and dead-code replacement, so the harness seeds and restores it); the data
order depends only on (seed, epoch) (:class:`~.data.ResumableSampler`), so the continued
steps see the same batches and produce the same losses as an uninterrupted run.

Training-only parts. A model may hold a submodule named :data:`TRAINING_ONLY` (the student's
phase 2 keeps V_ψ, the jointly trained CTMC and the S45 gate weights there): it is optimised,
averaged and resumed like the rest, but its weights go to ``training_only.safetensors`` /
``training_only_ema.safetensors`` beside the model's, so ``model.safetensors`` and
``ema.safetensors`` hold exactly what inference loads (a plain model of the stage's class).

Layout of ``out_dir``::

    metrics.csv                       step, split, name, value (one row per scalar; splits
                                      train, val, and time: elapsed_s at each evaluation, the
                                      wall-clock seconds of training up to it, summed over
                                      every invocation: --resume continues the count)
    events/                           TensorBoard events (when tensorboard is installed)
    checkpoints/step-000100/          model.safetensors, ema.safetensors, state.pt,
                                      config.json (+ training_only*.safetensors, + whatever
                                      the stage adds)
    latest.json                       {"step": 100, "checkpoint": "checkpoints/step-000100"}
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import shutil
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from torch import nn
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.pipelines.cpu_share import usable_cpus
from sketch2colab.pipelines.plural import plural
from sketch2colab.pipelines.training.data import MotionWindowDataset, ResumableSampler, why_no_items

LATEST = "latest.json"
LR_SCHEDULES = ("constant", "cosine")
TRAINING_ONLY = "training_only"  # submodule name of parts trained with a model but not used at inference


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping of one training stage (Supp. S4.2 values in paper.toml).

    The learning rate warms up linearly over ``warmup_steps``, then stays at ``lr``
    (``lr_schedule = "constant"``) or follows a half cosine down to ``lr_final_ratio * lr`` at
    ``steps`` (``"cosine"``; resuming with another ``steps`` reshapes the rest of that curve).
    ``max_minutes`` > 0 stops the run after that much wall-clock time
    in the training loop (evaluation and checkpoint at the step reached); ``--resume``
    continues it to ``steps``. ``max_minutes_clock = "cpu"`` measures it in this process's CPU
    time instead (``time.process_time``), which other processes on a shared machine do not eat into.
    """

    out_dir: str = "runs/tiny/stage"
    steps: int = 200
    batch_size: int = 16
    lr: float = 3e-4
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.99)
    warmup_steps: int = 20
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    log_every: int = 10
    eval_every: int = 100
    checkpoint_every: int = 100
    seed: int = 0
    amp: bool = True
    num_workers: int = 0
    max_minutes: float = 0.0
    max_minutes_clock: str = "wall"
    lr_schedule: str = "constant"
    lr_final_ratio: float = 0.05

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every", "eval_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.weight_decay < 0 or self.warmup_steps < 0 or self.grad_clip < 0:
            raise ConfigError(f"train: need lr > 0, weight_decay/warmup_steps/grad_clip >= 0; got "
                              f"{self.lr}, {self.weight_decay}, {self.warmup_steps}, {self.grad_clip}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"train.ema_decay must be in [0, 1) (0 disables EMA), got {self.ema_decay}")
        if self.max_minutes < 0:
            raise ConfigError(f"train.max_minutes must be >= 0 (0 = no limit), got {self.max_minutes}")
        if self.max_minutes_clock not in ("wall", "cpu"):
            raise ConfigError(f"train.max_minutes_clock must be 'wall' or 'cpu', got {self.max_minutes_clock!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_final_ratio <= 1.0:
            raise ConfigError(f"train.lr_final_ratio must be in [0, 1], got {self.lr_final_ratio}")
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))


class Stage(Protocol):
    """What a training stage provides to :func:`fit`."""

    name: str
    train: TrainConfig

    def build_model(self) -> nn.Module: ...

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader: ...

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]: ...

    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]: ...

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None: ...


class ModelEMA:
    """Exponential moving average of float parameters; buffers (e.g. EMA codebooks) are copied.

    The effective decay warms up as min(decay, (1 + k) / (10 + k)) after k updates, so short
    runs are not dominated by the initial weights.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay, self.updates = decay, 0
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        # one multi-tensor kernel each, not a Python loop over the tensors
        torch._foreach_lerp_(list(self.module.parameters()), [p.detach() for p in model.parameters()], 1.0 - d)
        buffers = list(zip(self.module.buffers(), model.buffers()))
        if buffers:
            torch._foreach_copy_([e for e, _ in buffers], [b for _, b in buffers])


def _dist_info(device_name: str) -> tuple[int, int]:
    """(rank, world size) from torchrun's environment; initialises the process group
    (NCCL for ``--device cuda``, gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device_name == "cuda" and torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().contiguous().clone().cpu() for k, v in module.state_dict().items()}


def _save_weights(module: nn.Module, folder: Path, name: str) -> None:
    """``name``.safetensors (inference weights) and, when the module has :data:`TRAINING_ONLY`
    parts, ``training_only[_ema].safetensors`` with those."""
    state, prefix = _state_dict(module), TRAINING_ONLY + "."
    save_file({k: v for k, v in state.items() if not k.startswith(prefix)}, str(folder / f"{name}.safetensors"))
    extra = {k: v for k, v in state.items() if k.startswith(prefix)}
    if extra:
        save_file(extra, str(folder / (TRAINING_ONLY + ("_ema" if name == "ema" else "") + ".safetensors")))


def _load_weights(module: nn.Module, folder: Path, name: str, device: torch.device) -> None:
    """Inverse of :func:`_save_weights` (strict: every key of the module must be there)."""
    state = load_file(str(folder / f"{name}.safetensors"), device=str(device))
    extra = folder / (TRAINING_ONLY + ("_ema" if name == "ema" else "") + ".safetensors")
    if extra.is_file():
        state.update(load_file(str(extra), device=str(device)))
    module.load_state_dict(state)


def _rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    state = {"cpu": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def save_training_state(folder: Path, stage: Stage, model: nn.Module, ema: ModelEMA | None,
                        optimizer: torch.optim.Optimizer, scheduler: Any, step: int,
                        device: torch.device, elapsed_s: float = 0.0) -> None:
    """Write one checkpoint folder (rank 0 only) and point ``latest.json`` at it.

    ``elapsed_s``: wall-clock seconds of training so far (all invocations), which a resumed
    run continues from.
    """
    tmp = folder.with_name(folder.name + ".tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    _save_weights(model, tmp, "model")
    if ema is not None:
        _save_weights(ema.module, tmp, "ema")
    torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "step": step,
                "ema_updates": ema.updates if ema else 0, "rng": _rng_state(device),
                "elapsed_s": float(elapsed_s)}, tmp / "state.pt")
    stage.save_checkpoint(ema.module if ema is not None else model, tmp)
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    atomic_write_json(folder.parent.parent / LATEST,
                      {"step": step, "checkpoint": str(folder.relative_to(folder.parent.parent))})


def latest_checkpoint(out_dir: Path) -> Path | None:
    """The folder ``latest.json`` points at, or None when there is none."""
    path = Path(out_dir) / LATEST
    if not path.is_file():
        return None
    return Path(out_dir) / json.loads(path.read_text())["checkpoint"]


def load_training_state(folder: Path, model: nn.Module, ema: ModelEMA | None,
                        optimizer: torch.optim.Optimizer, scheduler: Any,
                        device: torch.device) -> tuple[int, float]:
    """Restore a checkpoint written by :func:`save_training_state`.

    Returns:
        (its step, the seconds of training it records; 0 for checkpoints older than that field).
    """
    try:
        _load_weights(model, folder, "model", device)
        state = torch.load(folder / "state.pt", map_location="cpu", weights_only=True)
        if ema is not None:
            _load_weights(ema.module, folder, "ema", device)
            ema.updates = int(state["ema_updates"])
    except (OSError, RuntimeError, KeyError) as err:
        raise InputFormatError(f"{folder}: unreadable checkpoint ({err}); delete it to start over") from None
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["rng"]["cpu"])
    if device.type == "cuda" and "cuda" in state["rng"]:
        torch.cuda.set_rng_state(state["rng"]["cuda"], device)
    return int(state["step"]), float(state.get("elapsed_s", 0.0))


def last_logged(path: Path, split: str) -> dict[str, float]:
    """The scalars of ``split`` logged at its latest step in a metrics.csv ({} when none)."""
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["split"] == split]
    if not rows:
        return {}
    step = max(int(r["step"]) for r in rows)
    return {r["name"]: float(r["value"]) for r in rows if int(r["step"]) == step}


class MetricLog:
    """metrics.csv (long format) and, when available, TensorBoard events; rank 0 only."""

    def __init__(self, out_dir: Path, keep_until: int, enabled: bool) -> None:
        self.enabled, self.path = enabled, out_dir / "metrics.csv"
        self.writer = None
        if not enabled:
            return
        out_dir.mkdir(parents=True, exist_ok=True)
        rows = []
        if self.path.is_file():  # drop rows logged after the checkpoint we resume from
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= keep_until]
        with self.path.open("w", newline="") as f:
            w = csv.DictWriter(f, ["step", "split", "name", "value"])
            w.writeheader()
            w.writerows(rows)
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(out_dir / "events"))
        except ImportError:
            self.writer = None

    def log(self, step: int, split: str, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        with self.path.open("a", newline="") as f:
            w = csv.writer(f)
            for name, value in values.items():
                w.writerow([step, split, name, repr(float(value))])
        if self.writer is not None:
            for name, value in values.items():
                self.writer.add_scalar(f"{split}/{name}", float(value), step)

    def last(self, split: str) -> dict[str, float]:
        """The scalars of ``split`` logged at its latest step ({} when none)."""
        return last_logged(self.path, split) if self.enabled else {}

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def resolve_device(name: str) -> torch.device:
    """``cpu`` or ``cuda`` (the local rank's GPU under torchrun); a clear error without CUDA."""
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"--device must be cpu or cuda, got {name!r}")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda: no CUDA device is available; use --device cpu")
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def _autocast(device: torch.device, enabled: bool):
    if device.type == "cuda" and enabled:
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return nullcontext()


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Multiplier of ``cfg.lr`` for optimiser step ``step`` (0-based): warm-up, then the schedule."""
    warm = max(cfg.warmup_steps, 1)
    if step + 1 < warm or cfg.lr_schedule == "constant":
        return min(1.0, (step + 1) / warm)
    progress = min(1.0, (step + 1 - warm) / max(cfg.steps - warm, 1))
    return cfg.lr_final_ratio + (1.0 - cfg.lr_final_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _optimizer(model: nn.Module, cfg: TrainConfig) -> tuple[torch.optim.Optimizer, Any]:
    params = [p for p in model.parameters() if p.requires_grad]
    # The fused kernel (one pass over all parameters, not a loop over tensors) where torch has it
    # for these tensors: the tiny models' steps are many small tensors (benchmarks/vqvae_step_speed.py).
    fused = bool(params) and all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)
    opt = torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay, fused=fused)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg))
    return opt, sched


@dataclass
class _Run:
    """What the training loop carries: the stage, the model (and its DDP wrapper), the optimiser,
    loaders, the metric log, where it runs, when this invocation started and how many seconds
    earlier invocations trained (from the checkpoint it resumed)."""

    stage: Stage
    net: nn.Module
    model: nn.Module
    ema: ModelEMA | None
    optimizer: torch.optim.Optimizer
    scheduler: Any
    train_loader: DataLoader
    val_loader: DataLoader | None
    log: MetricLog
    device: torch.device
    rank: int
    world: int
    started: float
    elapsed_before: float = 0.0
    cpu_started: float = field(default_factory=time.process_time)

    def elapsed_s(self) -> float:
        """Wall-clock seconds of training of this run folder, over all invocations."""
        return self.elapsed_before + time.monotonic() - self.started

    def out_of_time(self) -> bool:
        """True once ``max_minutes`` have passed on ``max_minutes_clock`` (rank 0's clock decides for every rank)."""
        limit = self.stage.train.max_minutes
        if limit <= 0:
            return False
        if self.stage.train.max_minutes_clock == "cpu":
            spent = time.process_time() - self.cpu_started
        else:
            spent = time.monotonic() - self.started
        flag = torch.tensor(float(spent > 60.0 * limit), device=self.device)
        if self.world > 1:
            dist.broadcast(flag, src=0)  # NCCL needs the flag on the rank's GPU, hence device=
        return bool(flag)


def fit(stage: Stage, device_name: str = "cpu", resume: bool = False) -> dict[str, float]:
    """Train ``stage`` to ``stage.train.steps`` steps (or ``max_minutes``); returns the last val metrics.

    A run that is already complete trains nothing and returns the val metrics it logged last.
    """
    cfg, out_dir = stage.train, Path(stage.train.out_dir)
    rank, world = _dist_info(device_name)
    device = resolve_device(device_name)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    torch.manual_seed(cfg.seed)
    model = stage.build_model().to(device)
    ema = ModelEMA(model, cfg.ema_decay) if cfg.ema_decay > 0 else None
    optimizer, scheduler = _optimizer(model, cfg)
    step, elapsed = 0, 0.0
    found = latest_checkpoint(out_dir) if resume else None
    if resume and found is None and rank == 0:
        print(f"no checkpoint in {out_dir}; starting from step 0")
    if found is not None:
        step, elapsed = load_training_state(found, model, ema, optimizer, scheduler, device)
    elif not resume and (out_dir / LATEST).exists():
        raise ConfigError(f"{out_dir} already holds a run; pass --resume to continue it or choose "
                          f"another train.out_dir")
    if step >= cfg.steps:  # nothing to train: report the figures logged last, build no loader
        if rank == 0:
            print(f"{out_dir}: already at step {step} of {cfg.steps}; nothing to train "
                  f"(raise {stage.name}.train.steps to train further)")
        return last_logged(out_dir / "metrics.csv", "val") if rank == 0 else {}
    _report_worker_cap(cfg, rank)
    train_loader = stage.build_loader("train", rank, world)
    val_loader = stage.build_loader("val") if rank == 0 else None
    net = nn.parallel.DistributedDataParallel(model) if world > 1 else model
    log = MetricLog(out_dir, step, enabled=rank == 0)
    run = _Run(stage, net, model, ema, optimizer, scheduler, train_loader, val_loader, log, device,
               rank, world, time.monotonic(), elapsed)
    metrics = _loop(run, step) or log.last("val")
    log.close()
    if world > 1:
        dist.barrier()
    return metrics


def _train_step(run: _Run, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    """One optimiser step: forward (autocast on CUDA), backward, clip, AdamW, LR schedule, EMA."""
    cfg = run.stage.train
    run.net.train()
    with _autocast(run.device, cfg.amp):
        loss, parts = run.stage.train_step(run.net, _to_device(batch, run.device))
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip > 0:
        parts["grad_norm"] = float(nn.utils.clip_grad_norm_(run.model.parameters(), cfg.grad_clip))
    run.optimizer.step()
    run.scheduler.step()
    if run.ema is not None:
        run.ema.update(run.model)
    return loss.detach(), parts


def _loop(run: _Run, step: int) -> dict[str, float]:
    cfg, stage = run.stage.train, run.stage
    per_epoch = len(run.train_loader)
    if per_epoch == 0:
        dataset = run.train_loader.dataset
        reason = why_no_items(dataset, "train") if isinstance(dataset, MotionWindowDataset) else ""
        raise InputFormatError(f"stage {stage.name}: the training split has no items"
                               + (f": {reason}" if reason else ""))
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {stage.name}", disable=None if run.rank == 0 else True)
    metrics: dict[str, float] = {}
    tick, ticks, stop = time.perf_counter(), 0, step >= cfg.steps
    while not stop:
        epoch, offset = divmod(step, per_epoch)
        run.train_loader.sampler.set_epoch(epoch)
        run.train_loader.sampler.set_start(offset * cfg.batch_size)
        for batch in run.train_loader:
            if hasattr(stage, "begin_step"):  # stages whose objective depends on the step (the student's phases)
                stage.begin_step(step)
            loss, parts = _train_step(run, batch)
            step, ticks = step + 1, ticks + 1
            stop = step >= cfg.steps or run.out_of_time()
            if step % cfg.log_every == 0 or stop:
                rate = ticks / max(time.perf_counter() - tick, 1e-9)
                run.log.log(step, "train", {"loss": float(loss), "lr": run.scheduler.get_last_lr()[0], **parts})
                bar.set_postfix(loss=f"{float(loss):.4f}", steps_per_s=f"{rate:.2f}")
                tick, ticks = time.perf_counter(), 0
            bar.update(1)
            metrics = _periodic(run, step, final=stop) or metrics
            if stop:
                break
    bar.close()
    return metrics


def _periodic(run: _Run, step: int, final: bool) -> dict[str, float] | None:
    """Evaluate (rank 0, EMA weights) and checkpoint when due, and always at the final step."""
    cfg, out_dir = run.stage.train, Path(run.stage.train.out_dir)
    metrics = None
    if (run.rank == 0 and (step % cfg.eval_every == 0 or final) and run.val_loader is not None
            and len(run.val_loader)):
        evaluated = run.ema.module if run.ema is not None else run.model
        evaluated.eval()
        with torch.no_grad(), _autocast(run.device, cfg.amp):
            metrics = run.stage.evaluate(evaluated, run.val_loader)
        run.log.log(step, "val", metrics)
        run.log.log(step, "time", {"elapsed_s": run.elapsed_s()})
    if step % cfg.checkpoint_every == 0 or final:
        if run.rank == 0:
            save_training_state(out_dir / "checkpoints" / f"step-{step:06d}", run.stage, run.model, run.ema,
                                run.optimizer, run.scheduler, step, run.device, elapsed_s=run.elapsed_s())
        if run.world > 1:
            dist.barrier()
    return metrics


def make_loader(dataset: Dataset, cfg: TrainConfig, collate: Callable[[list], dict], shuffle: bool,
                rank: int = 0, world: int = 1) -> DataLoader:
    """A DataLoader over a :class:`ResumableSampler` (shuffled by (seed, epoch) when ``shuffle``).

    Incomplete last batches are dropped when shuffling and a full batch exists. The loader's
    own generator keeps DataLoader bookkeeping off torch's global RNG, which resume restores.
    Worker processes: ``cfg.num_workers``, at most :func:`loader_workers` allows.
    """
    sampler = ResumableSampler(dataset, seed=cfg.seed, shuffle=shuffle, num_replicas=world, rank=rank)
    return DataLoader(dataset, batch_size=cfg.batch_size, sampler=sampler, collate_fn=collate,
                      num_workers=loader_workers(cfg.num_workers), drop_last=shuffle and sampler.num_samples >= cfg.batch_size,
                      generator=torch.Generator().manual_seed(cfg.seed))


def loader_workers(requested: int) -> int:
    """DataLoader worker processes for ``train.num_workers = requested``: at most one fewer than
    the usable CPUs (one is the training process's), so ``num_workers = 4`` (paper.toml) starts
    one worker on a 2-CPU machine instead of four processes competing for two cores."""
    return max(0, min(requested, usable_cpus() - 1))


def _report_worker_cap(cfg: TrainConfig, rank: int) -> None:
    workers = loader_workers(cfg.num_workers)
    if rank == 0 and workers < cfg.num_workers:
        print(f"train.num_workers = {cfg.num_workers}: starting {plural(workers, 'DataLoader worker')}, "
              f"as this process may use {plural(usable_cpus(), 'CPU')} (one is the training process's)")


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
