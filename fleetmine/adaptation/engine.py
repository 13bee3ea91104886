"""Training engine (CONVENTIONS.md 5): frozen ``TrainConfig`` -> ``train`` -> ``train_steps`` /
``detect``. Adam, batch 1 image, horizontal flip + gamma augmentation, checkpoints every
``checkpoint_every`` steps (model, optimiser, step, every random state, the curve so far) to
``<checkpoint_dir>/last.pt``; a run started again with ``resume`` continues from there and gives
the same weights as an uninterrupted run. Ctrl-C writes a checkpoint and raises AdaptationError.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fleetmine.adaptation.data import DetectionSample, JointSampler, augment, to_target
from fleetmine.adaptation.model import Detector
from fleetmine.adaptation.subselect import SubselectionRules, enable_subselection
from fleetmine.core.errors import AdaptationError

__all__ = ["Detections", "Progress", "TrainConfig", "TrainResult", "detect", "reestimate_batchnorm", "train"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One training run.

    Attributes:
        steps: update steps (one image each); lr: Adam learning rate, multiplied by ``lr_drop``
            for the last third of the steps (the paper: 1e-6 -> 1e-7 for a pretrained net).
        subselection: anchor subselection rules for mined samples; None = stock labels everywhere.
        flip, gamma_range: augmentation; seed: sampling, augmentation and torch seed.
        checkpoint_dir: where ``last.pt`` goes (None = no checkpoints); checkpoint_every: steps.
        resume: continue from ``checkpoint_dir/last.pt`` when it exists.
        eval_every: steps between evaluation callbacks (0 = only at the start and the end).
        threads: torch intra-op threads (None leaves torch's setting).
        freeze_bn: keep BatchNorm running statistics fixed (affine parameters still train), so
            fine-tuning changes the detector only through its labels.
    """

    steps: int = 300
    lr: float = 1e-4
    lr_drop: float = 0.1
    weight_decay: float = 0.0
    subselection: SubselectionRules | None = None
    flip: bool = True
    gamma_range: tuple[float, float] = (0.7, 1.4)
    seed: int = 0
    checkpoint_dir: Path | None = None
    checkpoint_every: int = 100
    resume: bool = True
    eval_every: int = 0
    threads: int | None = None
    freeze_bn: bool = False

    def __post_init__(self) -> None:
        if self.steps < 0 or self.lr <= 0 or self.checkpoint_every < 1 or self.eval_every < 0:
            raise AdaptationError(f"invalid training config: steps {self.steps}, lr {self.lr}, checkpoint_every "
                                  f"{self.checkpoint_every}, eval_every {self.eval_every} (need >= 0, > 0, >= 1, >= 0).")


@dataclass(frozen=True, kw_only=True)
class Progress:
    """Reported after every step: step done, total steps, the step's loss and its parts."""

    step: int
    total: int
    loss: float
    parts: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class TrainResult:
    """What a run did: steps, mean loss per 10-step window, the evaluation curve, seconds."""

    steps: int
    losses: tuple[float, ...]
    curve: tuple[Mapping[str, Any], ...]
    seconds: float
    resumed_from: int = 0


@dataclass(frozen=True, kw_only=True, eq=False)
class Detections:
    """Detections of one image: boxes (N, 4) px (x2/y2 exclusive), scores (N,), classes."""

    boxes: npt.NDArray[np.float32]
    scores: npt.NDArray[np.float32]
    classes: tuple[str, ...]


def detect(detector: Detector, images: Sequence[npt.NDArray[np.uint8]], *, score_threshold: float = 0.0
           ) -> list[Detections]:
    """Run the detector (eval mode, no gradients) on RGB images; outputs of no fleetmine class dropped."""
    import torch

    model = detector.model
    was_training = model.training
    model.eval()
    out = []
    with torch.inference_mode():
        for image in images:
            x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
            raw = model([x])[0]
            labels = raw["labels"].numpy()
            names = [detector.class_of_output[int(i)] for i in labels]
            keep = np.array([n is not None for n in names], bool) & (raw["scores"].numpy() >= score_threshold)
            out.append(Detections(boxes=raw["boxes"].numpy()[keep].astype(np.float32),
                                  scores=raw["scores"].numpy()[keep].astype(np.float32),
                                  classes=tuple(n for n, k in zip(names, keep) if k)))  # type: ignore[misc]
    model.train(was_training)
    return out


def _lr(config: TrainConfig, step: int) -> float:
    return config.lr * (config.lr_drop if step >= (2 * config.steps) // 3 else 1.0)


def _save(path: Path, state: Mapping[str, Any]) -> None:
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        torch.save(dict(state), tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _load(path: Path) -> dict[str, Any]:
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # a truncated or foreign file
        raise AdaptationError(f"the training checkpoint {str(path)!r} does not load ({err}); delete it to start "
                              "afresh or pass resume=False.") from err


@dataclass
class _State:
    step: int = 0
    losses: list[float] = field(default_factory=list)
    window: list[float] = field(default_factory=list)
    curve: list[dict[str, Any]] = field(default_factory=list)


def _snapshot(detector: Detector, optimiser: Any, sampler: JointSampler, aug_rng: np.random.Generator,
              state: _State, config: TrainConfig) -> dict[str, Any]:
    import torch

    return {"model": detector.model.state_dict(), "optimiser": optimiser.state_dict(), "step": state.step,
            "losses": list(state.losses), "window": list(state.window), "curve": list(state.curve),
            "sampler": sampler.state(), "augment": aug_rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "config": {k: str(v) for k, v in asdict(config).items()}}


def _restore(path: Path, detector: Detector, optimiser: Any, sampler: JointSampler,
             aug_rng: np.random.Generator, state: _State) -> None:
    import torch

    data = _load(path)
    try:
        detector.model.load_state_dict(data["model"])
        optimiser.load_state_dict(data["optimiser"])
    except (KeyError, RuntimeError, ValueError) as err:
        raise AdaptationError(f"the training checkpoint {str(path)!r} does not fit this detector: {err}") from err
    sampler.restore(data["sampler"])
    aug_rng.bit_generator.state = data["augment"]
    torch.set_rng_state(data["torch_rng"])
    state.step, state.losses, state.window, state.curve = (int(data["step"]), list(data["losses"]),
                                                           list(data["window"]), list(data["curve"]))


def _train_mode(model: Any, freeze_bn: bool) -> None:
    from torch import nn

    model.train()
    if freeze_bn:
        for module in model.modules():
            if isinstance(module, nn.modules.batchnorm._BatchNorm):
                module.eval()


def _step(detector: Detector, optimiser: Any, sample: DetectionSample, config: TrainConfig) -> tuple[float, dict[str, float]]:
    import torch

    outputs = {c: i for i, c in enumerate(detector.class_of_output) if c is not None}
    image, target = to_target(sample, outputs, subselect=config.subselection is not None)
    losses = detector.model([image], [target])
    # a head with nothing sampled (every proposal ignored on a frame without positives) gives 0/0:
    # it has no gradient to give, so it is left out of the step
    losses = {k: v for k, v in losses.items() if bool(torch.isfinite(v))}
    if not losses:
        return 0.0, {}
    total = sum(losses.values())
    optimiser.zero_grad(set_to_none=True)
    total.backward()
    optimiser.step()
    return float(total.detach()), {k: float(v.detach()) for k, v in losses.items()}


def _samples(sampler: JointSampler, aug_rng: np.random.Generator, config: TrainConfig) -> Iterator[DetectionSample]:
    for sample in sampler:
        yield augment(sample, aug_rng, flip=config.flip, gamma_range=config.gamma_range)


def train(detector: Detector, datasets: Sequence[Sequence[DetectionSample]], config: TrainConfig, *,
          progress: Callable[[Progress], None] | None = None,
          evaluate: Callable[[Detector, int], Mapping[str, Any]] | None = None) -> TrainResult:
    """Fine-tune ``detector`` in place on ``datasets`` (equal-probability joint sampling).

    ``evaluate(detector, step)`` is called at step 0 (fresh runs), every ``eval_every`` steps and at
    the end; its results form ``TrainResult.curve`` (kept across a resume)."""
    import torch

    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    sampler = JointSampler(datasets, seed=config.seed)
    aug_rng = np.random.default_rng([config.seed, 0xA06])
    model = detector.model
    enable_subselection(model, config.subselection)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.lr,
                                 weight_decay=config.weight_decay)
    state = _State()
    ckpt = None if config.checkpoint_dir is None else Path(config.checkpoint_dir) / "last.pt"
    if ckpt is not None and config.resume and ckpt.is_file():
        _restore(ckpt, detector, optimiser, sampler, aug_rng, state)
        log.info("resumed %s at step %d", ckpt, state.step)
    resumed_from, start = state.step, time.perf_counter()
    if evaluate is not None and state.step == 0 and not state.curve:
        state.curve.append(dict(evaluate(detector, 0)))
    _train_mode(model, config.freeze_bn)
    stream = _samples(sampler, aug_rng, config)
    try:
        while state.step < config.steps:
            for group in optimiser.param_groups:
                group["lr"] = _lr(config, state.step)
            loss, parts = _step(detector, optimiser, next(stream), config)
            state.step += 1
            state.window.append(loss)
            if len(state.window) == 10 or state.step == config.steps:
                state.losses.append(float(np.mean(state.window)))
                state.window = []
            if evaluate is not None and ((config.eval_every and state.step % config.eval_every == 0)
                                         or state.step == config.steps):
                state.curve.append(dict(evaluate(detector, state.step)))
                _train_mode(model, config.freeze_bn)
            if ckpt is not None and (state.step % config.checkpoint_every == 0 or state.step == config.steps):
                _save(ckpt, _snapshot(detector, optimiser, sampler, aug_rng, state, config))
            if progress is not None:
                progress(Progress(step=state.step, total=config.steps, loss=loss, parts=parts))
    except KeyboardInterrupt as err:
        where = "no checkpoint (checkpoint_dir is None)"
        if ckpt is not None:
            _save(ckpt, _snapshot(detector, optimiser, sampler, aug_rng, state, config))
            where = f"its checkpoint {str(ckpt)!r}; run again with resume to continue"
        raise AdaptationError(f"training was interrupted after step {state.step} of {config.steps}: {where}.") from err
    finally:
        model.eval()
    return TrainResult(steps=state.step, losses=tuple(state.losses), curve=tuple(state.curve),
                       seconds=time.perf_counter() - start, resumed_from=resumed_from)


def reestimate_batchnorm(detector: Detector, images: Sequence[npt.NDArray[np.uint8]], *, passes: int = 1,
                         momentum: float | None = None) -> None:
    """Re-estimate the backbone's BatchNorm running statistics on (unlabelled) ``images``; no
    weight changes. With ``momentum=None`` the statistics become the cumulative average."""
    import torch
    from torch import nn

    model = detector.model
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = momentum
    model.train()
    with torch.no_grad():
        for _ in range(passes):
            for image in images:
                x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
                batch, _ = model.transform([x])
                model.backbone(batch.tensors)
    for m, value in zip(norms, saved):
        m.momentum = value
    model.eval()
