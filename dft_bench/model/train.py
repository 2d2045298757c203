"""Training loop: seeded, resumable from checkpoints (state dicts only, loaded with ``weights_only=True``),
on CUDA when there, reporting progress through callbacks (the bar is drawn in ``cli/``).

Step s draws its pairs with ``numpy.random.default_rng([seed, s, b])`` (b the pair within the step), so a
run resumed from a checkpoint continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from dft_bench.model.bev import center_loss, center_targets
from dft_bench.model.checkpoint import one_line, read_state
from dft_bench.model.config import CLASSES, Config, config_from_dict
from dft_bench.model.data import RootPairs, TrainingPair
from dft_bench.model.heads import MEAN_SIZES
from dft_bench.model.losses import box_loss, flow_loss, segmentation_loss
from dft_bench.model.network import DetFlowNet, build_network
from dft_data.atomic import atomic_path, write_json, write_text
from dft_data.augment.augmentor import PairAugmentor
from dft_data.augment.config import AugmentConfig
from dft_data.errors import DftInputError
from dft_data.gtdb import GTDatabase
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import resolve_sequences

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "weights.pt"
CONFIG = "config.json"
HISTORY = "history.csv"
LOSS_NAMES = ("total", "seg", "box", "flow", "center")


class PairSource(Protocol):
    """Training pairs by index; ``sample`` may augment with the generator it is given."""

    def __len__(self) -> int: ...

    def sample(self, index: int, rng: np.random.Generator) -> TrainingPair: ...


def resolve_device(name: str) -> torch.device:
    """``auto``: CUDA when available, else CPU."""
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise RuntimeError("train.device is cuda but no CUDA device is available")
        return torch.device("cuda")
    return torch.device("cpu")


def one_cycle_lr(step: int, total: int, peak: float, pct_start: float = 0.3) -> float:
    """One-cycle cosine schedule (Smith's super-convergence, as torch's OneCycleLR defaults): from
    peak / 25 up to ``peak`` over the first ``pct_start`` of the steps, then down to peak / 2.5e5."""
    start, end = peak / 25.0, peak / 25.0 / 1e4
    up = max(1, int(round(pct_start * total)))
    if step < up:
        t = step / up
        return start + (peak - start) * (1 - math.cos(math.pi * t)) / 2
    t = (step - up) / max(1, total - up)
    return end + (peak - end) * (1 + math.cos(math.pi * min(t, 1.0))) / 2


def build_model(cfg: Config) -> DetFlowNet:
    """A freshly initialised network seeded by ``cfg.train.seed``."""
    return build_network(cfg.model, cfg.train.seed)


def sample_tensors(sample: TrainingPair, device: torch.device) -> dict[str, Tensor]:
    """The arrays of a sample as tensors on ``device``; ``boxes1`` / ``cls1`` (and 2) are the object boxes
    holding at least one input point, with class indices 0..2 (CPU: the centre targets are drawn there)."""
    objects = {}
    for n in ("1", "2"):
        boxes, classes = getattr(sample, "boxes" + n), getattr(sample, "classes" + n)
        seen = getattr(sample, "box_points" + n) > 0
        objects["boxes" + n] = torch.from_numpy(np.ascontiguousarray(boxes[seen]))
        objects["cls" + n] = torch.tensor([CLASSES.index(str(c)) for c in classes[seen]], dtype=torch.long)
    return objects | {
        **_points(sample, device),
        "seg1": torch.from_numpy(sample.seg1).to(device),
        "seg2": torch.from_numpy(sample.seg2).to(device),
        "point_boxes1": torch.from_numpy(sample.point_boxes1).to(device),
        "point_boxes2": torch.from_numpy(sample.point_boxes2).to(device),
        "flow": torch.from_numpy(sample.flow).to(device),
        "inbox": torch.from_numpy(sample.inbox).to(device),
    }


def _points(sample: TrainingPair, device: torch.device) -> dict[str, Tensor]:
    """The input points and the pillar encoder's points of both frames on ``device``, the same tensor
    where they are the same array (``bev_points`` 0), so nothing is copied to the device twice."""
    out = {}
    for n in ("1", "2"):
        points, bev = getattr(sample, "points" + n), getattr(sample, "bev_points" + n)
        out["points" + n] = torch.from_numpy(points).to(device)
        out["bev_points" + n] = out["points" + n] if bev is points else torch.from_numpy(bev).to(device)
    return out


def pair_losses(model: DetFlowNet, batch: dict[str, Tensor], cfg: Config) -> dict[str, Tensor]:
    """Losses of one pair: segmentation and box regression on both frames' key points, the in-box flow
    RMSE on frame t-1's key points, the centre head's weighted heatmap + box-code loss on both frames
    (0 without one), and the weighted total."""
    e1, e2, flow = model(batch["points1"], batch["points2"], batch["bev_points1"], batch["bev_points2"])
    t = cfg.train
    seg = box = center = torch.zeros((), device=flow.device)
    for e, n in ((e1, "1"), (e2, "2")):
        labels = batch["seg" + n][e.keypoint_index]
        seg = seg + segmentation_loss(e.logits, labels)
        box = box + box_loss(e.keypoints, e.box_codes, labels, batch["point_boxes" + n][e.keypoint_index])
        if e.heatmap is not None and e.center_codes is not None:
            targets = center_targets(
                batch["boxes" + n].numpy(),
                batch["cls" + n].numpy(),
                model.backbone.grid,
                cfg.model.center_min_radius,
                MEAN_SIZES.numpy(),
            )
            hm, code = center_loss(e.heatmap, e.center_codes, targets)
            center = center + t.center_weight * hm + t.center_box_weight * code
    fl = flow_loss(flow, batch["flow"][e1.keypoint_index], batch["inbox"][e1.keypoint_index].float())
    total = t.seg_weight * seg + t.box_weight * box + t.flow_weight * fl + center
    return {"total": total, "seg": seg, "box": box, "flow": fl, "center": center}


@dataclass(frozen=True)
class TrainResult:
    """Where a run left its outputs and its per-step losses (steps, 5) in LOSS_NAMES order."""

    out_dir: Path
    steps_run: int
    history: np.ndarray


def _save_checkpoint(
    path: Path, model: DetFlowNet, opt: torch.optim.Optimizer, step: int, hist: list
) -> None:
    state = {
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "step": step,
        "history": torch.tensor(hist, dtype=torch.float64).reshape(-1, len(LOSS_NAMES)),
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _write_history(path: Path, hist: list[list[float]]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["step", *LOSS_NAMES])
    for i, row in enumerate(hist):
        w.writerow([i + 1, *(f"{v:.6f}" for v in row)])
    write_text(path, buf.getvalue())


def _check_same_config(out_dir: Path, cfg: Config) -> None:
    path = out_dir / CONFIG
    if path.exists():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise DftInputError(path, f"invalid JSON: {e.msg}", line=e.lineno) from None
        previous = config_from_dict(data, path)
        if previous != cfg:
            raise DftInputError(path, "this folder holds a run with a different config; use another --out")


def train(
    cfg: Config,
    out_dir: str | Path,
    source: PairSource,
    progress: Callable[[int, int], None] | None = None,
    stop_after: int | None = None,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
) -> TrainResult:
    """Train (or resume) the run of ``cfg`` in ``out_dir`` on pairs of ``source``.

    Writes ``config.json``, ``checkpoint.pt`` every ``checkpoint_every`` steps and at the end,
    ``history.csv`` and, when all steps are done, ``weights.pt`` (the model's state dict). A finished run
    is skipped. ``stop_after`` ends this call after that many new steps (a checkpoint is written), so a
    run can be split across calls. ``progress(step, steps)`` is called before the first new step (with
    the step a resumed run starts at) and after each step; ``on_step(step, losses)`` after each step, with
    that step's mean losses by name.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if len(source) == 0:
        raise DftInputError(out, "no training pairs")
    _check_same_config(out, cfg)
    write_json(out / CONFIG, cfg.to_dict())
    t = cfg.train
    if t.threads > 0:
        torch.set_num_threads(t.threads)
    device = resolve_device(t.device)
    model = build_model(cfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    step, hist = 0, []
    ckpt = out / CHECKPOINT
    if ckpt.exists():
        state = read_state(ckpt, device)
        try:
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            step = int(state["step"])
            # runs from before the centre head have four loss columns; its loss was 0 there
            hist = [row + [0.0] * (len(LOSS_NAMES) - len(row)) for row in state["history"].tolist()]
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            raise DftInputError(ckpt, f"not a checkpoint of this run's model: {one_line(e)}") from None
    start = step
    end = t.steps if stop_after is None else min(t.steps, step + stop_after)
    model.train()
    if progress is not None:
        progress(step, t.steps)
    while step < end:
        lr = one_cycle_lr(step, t.steps, t.lr)
        for group in opt.param_groups:
            group["lr"] = lr
        opt.zero_grad(set_to_none=True)
        sums = dict.fromkeys(LOSS_NAMES, 0.0)
        for b in range(t.batch_pairs):
            rng = np.random.default_rng([t.seed, step, b])
            sample = source.sample(int(rng.integers(len(source))), rng)
            losses = pair_losses(model, sample_tensors(sample, device), cfg)
            (losses["total"] / t.batch_pairs).backward()
            for k in LOSS_NAMES:
                sums[k] += float(losses[k].detach()) / t.batch_pairs
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        step += 1
        hist.append([sums[k] for k in LOSS_NAMES])
        if on_step is not None:
            on_step(step, sums)
        if progress is not None:
            progress(step, t.steps)
        if step % t.checkpoint_every == 0 or step == end:
            _save_checkpoint(ckpt, model, opt, step, hist)
            _write_history(out / HISTORY, hist)
    if step == t.steps and (start < step or not (out / WEIGHTS).exists()):
        with atomic_path(out / WEIGHTS) as tmp:
            torch.save(model.state_dict(), tmp)
    return TrainResult(out, step - start, np.asarray(hist, dtype=np.float64).reshape(-1, len(LOSS_NAMES)))


def _resolve(base: Path, value: str) -> Path:
    p = Path(value)
    return p if p.is_absolute() else base / p


def training_sequences(cfg: Config, root: TrackingRoot) -> list[str]:
    """The training sequences of a config: ``train.seqs`` when given, else ``<split>-train``."""
    t = cfg.train
    available = root.sequences()
    if t.seqs:
        return resolve_sequences(seqs=list(t.seqs), available=available)
    return resolve_sequences(split=f"{t.split}-train", available=available)


def validation_sequences(cfg: Config, root: TrackingRoot) -> list[str]:
    """The validation sequences: ``train.val_seqs`` when given, else ``<split>-val``."""
    t = cfg.train
    available = root.sequences()
    if t.val_seqs:
        return resolve_sequences(seqs=list(t.val_seqs), available=available)
    return resolve_sequences(split=f"{t.split}-val", available=available)


def source_from_config(cfg: Config, base: Path) -> RootPairs:
    """The training pairs of ``cfg`` (paths relative to ``base``, the config file's folder), with the
    paired augmentation when ``train.augment`` is on."""
    t = cfg.train
    if not t.root:
        raise DftInputError(base, "train.root is not set")
    root = TrackingRoot(_resolve(base, t.root))
    augmentor = None
    if t.augment:
        aug_cfg = AugmentConfig()
        if t.augment_config:
            path = _resolve(base, t.augment_config)
            try:
                aug_cfg = AugmentConfig.from_dict(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, json.JSONDecodeError, ValueError, TypeError) as e:
                raise DftInputError(path, f"bad augmentation config: {e}") from None
        gtdb = GTDatabase.open(_resolve(base, t.gtdb)) if t.gtdb else None
        try:
            augmentor = PairAugmentor(aug_cfg, gtdb)
        except ValueError as e:
            raise DftInputError(base, f"augmentation: {e} (set train.gtdb)") from None
    return RootPairs(root, training_sequences(cfg, root), cfg.model, augmentor)
