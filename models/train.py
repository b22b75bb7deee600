"""Training loop: Adam, ReduceLROnPlateau on validation mIoU (mode='max'), checkpoints, resume, CSV + plot.

`forksense train CONFIG [--resume [--new-validation]]` runs `train(load_config(CONFIG))`. Everything
that can be checked before the first step is checked first (config, dataset layout, init checkpoint),
with one-line errors naming the file. Outputs in `cfg.out_dir`: `config.yaml` (effective config),
`last.pt` (every epoch, for --resume), `best.pt` (best validation mIoU; with --new-validation chosen
afresh on the resumed run's validation set), `metrics.csv` (one row per epoch) and `curves.png`.
Checkpoints hold the weights plus everything export needs: backbone, attention mode, classes, the
InputSpec with the mean/std computed from the training data, and the training-data description.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
import torch

from forksense.contracts.classes import BY_NAME, CLASSES, IGNORE_ID
from forksense.contracts.modelcard import InputSpec
from models.augment import AugmentConfig
from models.config import TrainConfig, save_config
from models.data import SegmentationDataset, build_cache, frames_with, stats_for
from models.losses import SegmentationLoss
from models.metrics import confusion, scores
from models.network import SegmentationNet
from models.randomise import RandomiseConfig

CHECKPOINT_KEYS = ("model", "backbone", "attention", "num_classes", "input_spec")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message is one line naming the file."""


def select_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: cuda requested but torch sees no CUDA device")
    return torch.device(name)


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint dict, validated; CheckpointError naming the file otherwise."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: checkpoint not found") from None
    except Exception as exc:  # torch raises many types for a corrupt file (pickle, zip, EOF, runtime)
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    missing = [k for k in CHECKPOINT_KEYS if not isinstance(ckpt, dict) or k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: not a forksense checkpoint (missing {missing})")
    return ckpt


def model_from_checkpoint(path: str | Path) -> tuple[SegmentationNet, dict]:
    """The network with the checkpoint's weights (eval mode) and the checkpoint dict."""
    ckpt = load_checkpoint(path)
    model = SegmentationNet(ckpt["backbone"], ckpt["num_classes"], ckpt["attention"])
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        raise CheckpointError(
            f"{path}: weights do not fit the network ({str(exc).splitlines()[0]})"
        ) from None
    return model.eval(), ckpt


def _load_init(model: SegmentationNet, path: Path) -> list[str]:
    """Fine-tune start: copy every tensor whose name and shape match; returns the names left new."""
    ckpt = load_checkpoint(path)
    if ckpt["backbone"] != model.backbone_name:
        raise CheckpointError(
            f"{path}: backbone {ckpt['backbone']} differs from the config's {model.backbone_name}"
        )
    own = model.state_dict()
    fitting = {k: v for k, v in ckpt["model"].items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(fitting, strict=False)
    return sorted(k for k in own if k not in fitting)  # e.g. the head's last layer when classes differ


def _checkpoint(model, optimizer, scheduler, epoch: int, best: float, spec: InputSpec, cfg, history) -> dict:
    return {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "epoch": epoch,
        "best_miou": best,
        "backbone": model.backbone_name,
        "attention": model.attention_mode,
        "num_classes": model.num_classes,
        "input_spec": spec.model_dump(mode="json"),
        "config": cfg.model_dump(mode="json"),
        "history": history,
        "training_data": describe_data(cfg),
    }


def describe_data(cfg: TrainConfig) -> str:
    return (
        f"{cfg.data.root} (train split '{cfg.data.train_split}', validation split '{cfg.data.valid_split}')"
    )


def _save(ckpt: dict, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint under the real name


def validate(model, loader, loss_fn, device, num_classes: int) -> dict:
    """Validation loss, mIoU, accuracy and per-class IoU over full scans (pixels = points here)."""
    model.eval()
    conf = np.zeros((num_classes, num_classes), np.int64)
    losses = []
    with torch.no_grad():
        for x, y in loader:
            logits = model(x.to(device))
            losses.append(loss_fn(logits, y.to(device)).item())
            pred = predict_labels(logits).cpu().numpy()
            conf += confusion(pred, y.numpy(), num_classes)
    s = scores(conf)
    return {"loss": float(np.mean(losses)), "miou": s["miou"], "accuracy": s["accuracy"], "iou": s["iou"]}


def predict_labels(logits: torch.Tensor) -> torch.Tensor:
    """Arg-max over the real classes: a return is never labelled 'unlabeled' (ignored in training)."""
    masked = logits.clone()
    masked[:, IGNORE_ID] = -torch.inf
    return masked.argmax(dim=1)


def auto_class_weights(entries, num_classes: int) -> list[float]:
    """(class frequency) ** -0.5 over the training labels, mean 1 over labelled classes, in [0.1, 10]."""
    counts = np.zeros(num_classes, np.int64)
    for e in entries:
        counts += np.bincount(np.load(e.labels_path).ravel(), minlength=num_classes)[:num_classes]
    counts[IGNORE_ID] = 0
    present = counts > 0
    w = np.zeros(num_classes)
    w[present] = (counts[present] / counts.sum()) ** -0.5
    w[present] /= w[present].mean()
    w[present] = np.clip(w[present], 0.1, 10.0)
    return [float(v) for v in w]


class Trainer:
    """One training run; build it (all checks happen here), then call run()."""

    def __init__(
        self, cfg: TrainConfig, resume: bool = False, progress: bool = True, new_validation: bool = False
    ):
        self.cfg, self.progress = cfg, progress
        torch.manual_seed(cfg.seed)
        torch.set_num_threads(cfg.threads)
        self.device = select_device(cfg.device)
        self.out = Path(cfg.out_dir)
        resume_ckpt = load_checkpoint(self.out / "last.pt") if resume else None
        self.model = SegmentationNet(
            cfg.backbone, cfg.num_classes, cfg.attention, weights_path=cfg.init.backbone_weights
        )
        self.new_params = _load_init(self.model, cfg.init.checkpoint) if cfg.init.checkpoint else []
        self._build_data(resume_ckpt)
        self.model.to(self.device)
        loss_kw = {**cfg.loss.model_dump(), "class_weights": self.class_weights}
        self.loss_fn = SegmentationLoss(**loss_kw).to(self.device)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay
        )
        # mode='max': the monitored value is mIoU, which should rise (the authors minimised it).
        self.scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            self.optimizer, mode="max", factor=cfg.optim.plateau_factor, patience=cfg.optim.plateau_patience
        )
        self.start_epoch, self.best, self.history = 0, -1.0, []
        if resume_ckpt is not None:
            self._restore(resume_ckpt)
            if new_validation:  # resumed on other data: earlier best scores were on another set
                self.best = -1.0

    def _build_data(self, resume_ckpt: dict | None) -> None:
        cfg = self.cfg
        cache = cfg.data.cache_dir or Path(cfg.data.root) / ".forksense_cache"
        base = InputSpec(height=cfg.height, width=cfg.width, normals=cfg.data.normals)
        train = build_cache(cfg.data.root, cfg.data.train_split, cache, base)
        valid = build_cache(cfg.data.root, cfg.data.valid_split, cache, base, cfg.data.valid_max_frames)
        if resume_ckpt is not None:
            self.spec = InputSpec.model_validate(resume_ckpt["input_spec"])
        else:
            self.spec = stats_for(train, base, cfg.data.stats_frames, cfg.seed)
        focus = tuple(BY_NAME[n].id for n in cfg.data.focus_classes)
        aug = AugmentConfig(
            cfg.data.crop_width, cfg.data.roll, cfg.data.flip_probability, focus, cfg.data.focus_probability
        )
        self.class_weights = cfg.loss.class_weights
        if self.class_weights == "auto":
            self.class_weights = auto_class_weights(train, cfg.num_classes)
        rand = RandomiseConfig(**cfg.data.randomise.model_dump()) if cfg.data.randomise else None
        self.train_set = SegmentationDataset(train, self.spec, aug, cfg.seed, rand)
        self.valid_set = SegmentationDataset(valid, self.spec, None)
        g = torch.Generator().manual_seed(cfg.seed)
        sampler = self._sampler(train, g)
        self.train_loader = torch.utils.data.DataLoader(
            self.train_set,
            batch_size=cfg.optim.batch_size,
            shuffle=sampler is None,
            sampler=sampler,
            drop_last=len(train) > cfg.optim.batch_size,
            generator=None if sampler is not None else g,
        )
        self.valid_loader = torch.utils.data.DataLoader(self.valid_set, batch_size=2)

    def _sampler(self, train, g: torch.Generator):
        """Frames with persons drawn person_frame_weight times as often (with replacement), or None."""
        weight = self.cfg.data.person_frame_weight
        if weight <= 1.0:
            return None
        has_person = frames_with(train, BY_NAME["person"].id)
        self.person_frames = int(has_person.sum())
        weights = torch.from_numpy(np.where(has_person, weight, 1.0))
        return torch.utils.data.WeightedRandomSampler(weights, len(train), replacement=True, generator=g)

    def _restore(self, ckpt: dict) -> None:
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        self.start_epoch = int(ckpt["epoch"]) + 1
        self.best = float(ckpt["best_miou"])
        self.history = list(ckpt.get("history", []))

    def train_epoch(self, epoch: int) -> float:
        from tqdm import tqdm

        self.model.train()
        self.train_set.epoch = epoch
        limit = self.cfg.optim.max_steps_per_epoch or len(self.train_loader)
        losses = []
        bar = tqdm(total=min(limit, len(self.train_loader)), desc=f"epoch {epoch}", disable=not self.progress)
        for step, (x, y) in enumerate(self.train_loader):
            if step >= limit:
                break
            bf16 = self.cfg.optim.autocast == "bf16"
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
                logits = self.model(x.to(self.device))
            loss = self.loss_fn(logits.float(), y.to(self.device))
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
            bar.update(1)
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
            if not self.progress and step % 10 == 9:  # a log line now and then for log files
                print(f"  epoch {epoch} step {step + 1}: loss {np.mean(losses[-10:]):.4f}", flush=True)
        bar.close()
        return float(np.mean(losses)) if losses else float("nan")

    def run(self) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        save_config(self.cfg, self.out / "config.yaml")
        started = time.monotonic()
        for epoch in range(self.start_epoch, self.cfg.optim.epochs):
            budget = self.cfg.optim.max_minutes
            if budget is not None and time.monotonic() - started > 60 * budget:
                print(f"stopping before epoch {epoch}: max_minutes {budget} reached", flush=True)
                break
            t0 = time.monotonic()
            train_loss = self.train_epoch(epoch)
            val = validate(self.model, self.valid_loader, self.loss_fn, self.device, self.cfg.num_classes)
            self.scheduler.step(val["miou"])
            row = {
                "epoch": epoch,
                "train_loss": train_loss,
                "val_loss": val["loss"],
                "val_miou": val["miou"],
                "val_accuracy": val["accuracy"],
                "lr": self.optimizer.param_groups[0]["lr"],
                "seconds": time.monotonic() - t0,
                **{f"iou_{c.name}": float(val["iou"][c.id]) for c in CLASSES if c.id != IGNORE_ID},
            }
            self.history.append(row)
            improved = val["miou"] > self.best
            self.best = max(self.best, val["miou"])
            ckpt = _checkpoint(
                self.model,
                self.optimizer,
                self.scheduler,
                epoch,
                self.best,
                self.spec,
                self.cfg,
                self.history,
            )
            _save(ckpt, self.out / "last.pt")
            if improved:
                _save(ckpt, self.out / "best.pt")
            write_metrics(self.history, self.out)
            print(
                f"epoch {epoch}: train loss {train_loss:.4f}  val loss {val['loss']:.4f}  "
                f"val mIoU {100 * val['miou']:.2f}%  lr {row['lr']:.2e}  {row['seconds']:.0f}s",
                flush=True,
            )
        return {"best_miou": self.best, "epochs": len(self.history), "out_dir": str(self.out)}


def write_metrics(history: list[dict], out: Path) -> None:
    """metrics.csv (one row per epoch) and curves.png (losses and validation mIoU)."""
    if not history:
        return
    with open(out / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(epochs, [r["train_loss"] for r in history], label="train")
    a.plot(epochs, [r["val_loss"] for r in history], label="validation")
    a.set_xlabel("epoch")
    a.set_ylabel("loss")
    a.legend()
    b.plot(epochs, [100 * r["val_miou"] for r in history], label="mIoU")
    for name in ("person", "lane_marking"):
        b.plot(epochs, [100 * r[f"iou_{name}"] for r in history], label=f"{name} IoU", linestyle="--")
    b.set_xlabel("epoch")
    b.set_ylabel("validation %")
    b.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=80)
    plt.close(fig)


def train(
    cfg: TrainConfig, resume: bool = False, progress: bool = True, new_validation: bool = False
) -> dict:
    """Build (every check before the first step) and run one training."""
    return Trainer(cfg, resume=resume, progress=progress, new_validation=new_validation).run()
