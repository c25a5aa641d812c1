"""Training loop of the correspondence network: data, AdamW, checkpoints, logs.

Deterministic by seed: the batch of step s is drawn from ``default_rng([seed, s])``,
so a resumed run sees the same data as an uninterrupted one. A run directory holds
``config.yaml`` (resolved), ``checkpoint.eqx`` + ``checkpoint.json`` (model and
optimiser, written every `checkpoint_every_s` seconds and at the end), ``best.eqx`` +
``best.json`` (weights with the lowest validation EPE, the file to ship),
``log.jsonl`` (one JSON object per logged step / validation) and ``loss.png``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import pathlib
import queue
import sys
import threading
import time
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxloc.config import config_from_dict, config_to_dict, dump_config
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_bytes, atomic_write_text
from jaxloc.net._config import NetConfig
from jaxloc.net._losses import Batch, flow_losses
from jaxloc.net._model import CorrespondenceNet
from jaxloc.net._pairs import KINDS, PRESETS, sample_pair
from jaxloc.net._weights import load_weights, save_weights
from jaxloc.net._widen import widen

__all__ = [
    "warm_start",
    "BALossConfig", "DataConfig", "TrainConfig", "bank_windows", "make_batch", "make_windows", "make_optimizer", "make_train_step", "train",
    "validation_pairs", "validation_windows",
]  # fmt: skip


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Where training pairs come from.

    - `source`: "pairs" (procedural layered pairs with exact flow, :mod:`jaxloc.net._pairs`),
      "synth" (clips of the rain city renderer, :mod:`jaxloc.synth`), "mix" (both,
      `synth_fraction` of each batch from the renderer: temporal pairs of 3-frame clips,
      all weather presets, moving vehicles on; the renderer costs seconds per clip on a
      CPU, so "mix"/"synth" are meant for the GPU config), or "bank": `synth_fraction`
      of each batch drawn from a pre-rendered clip bank at `bank` (``train/render_bank.py``;
      stereo and temporal pairs up to `bank_max_gap` frames apart, weather applied per
      pair), the rest procedural. The last `bank_val_clips` clips of the bank are held
      out for validation.
    - `real_bank`, `real_fraction`: a second bank of the same format made from real,
      unlabeled stereo video with classical teachers (``train/make_real_bank.py``:
      ORB-VO poses, left–right-checked SGBM depth, DIS static check); each bank pair and
      each BA window is drawn from it with probability `real_fraction`. Its last
      `bank_val_clips` // 4 clips are held out and validated as ``val_real_*``.
    - `still_fraction`: share of the real bank's temporal pairs made instead from one
      real frame and a camera motion drawn for it (:func:`jaxloc.synth.still_pair`: the
      frame re-rendered over its SGBM depth, the induced flow an exact label, occlusions
      and holes masked), real texture with labels that do not depend on ORB-VO's poses
      or a static scene. `still_motion`: (largest forward travel in m, largest yaw in
      degrees) of those motions (:func:`jaxloc.synth.sample_motion`).
    - `warm_fraction`: share of pairs whose iterations start from a perturbed ground
      truth instead of identity, as the VO's tracking and window edges start from
      predicted poses: the block-mean flow scaled by U(`warm_scale`) (over- and
      undershooting, as a wrong speed does), shifted by N(0, 0.5) px (a rotation error)
      plus N(0, 0.25) px per block (all at 1/8). Without overshooting pairs the network
      learns to correct flows that fall short but not ones that go too far, and a VO
      started from a constant-velocity prediction then runs away.
    - `near_fraction`: share of pairs (beside the `warm_fraction` ones) whose iterations
      start at the block-mean ground truth itself, scaled by U(1 ∓ `near_scale`) and
      moved by N(0, `near_sigma`) per block (1/8 px): the VO's own case, a tracked frame
      started from a good constant-velocity prediction and window edges from poses BA
      has already fitted. The wide warm starts are never within half a cell of the
      answer (their shift alone is N(0, 0.5)), so without these the network is never
      taught the start the VO gives it most (``eval/diagnose_flow.py``'s "warm" columns
      measure it there).
    - `height`, `width`: image size (multiples of 8). Bank clips stored larger are
      drawn as random crops of this size (:class:`jaxloc.synth.ClipBank`): a real bank
      made at 192×640 and drawn at 96×320 trains the doubled resolution's motions and
      texture scale at the cost of the working one. `stereo_fraction`: share of
      left→right pairs (the rest are temporal). `presets` / `preset_weights`: weather.
    - `max_disparity`, `max_motion` (px), `max_objects`: ranges of the procedural pairs.
    - `step_fraction_min`: per pair, each iteration adopts a random fraction in
      [min, 1] of its revision, imitating BA (so the residual input is exercised).
    """

    source: str = "pairs"
    height: int = 96
    width: int = 320
    stereo_fraction: float = 0.5
    presets: tuple[str, ...] = PRESETS
    preset_weights: tuple[float, ...] = (0.4, 0.2, 0.25, 0.15)
    max_disparity: float = 40.0
    max_motion: float = 24.0
    max_objects: int = 4
    step_fraction_min: float = 0.5
    synth_fraction: float = 0.5
    bank: str = ""
    bank_max_gap: int = 8
    bank_val_clips: int = 40
    warm_fraction: float = 0.0
    warm_scale: tuple[float, float] = (0.3, 1.9)
    near_fraction: float = 0.0
    near_scale: float = 0.1
    near_sigma: float = 0.05
    real_bank: str = ""
    real_fraction: float = 0.0
    still_fraction: float = 0.0
    still_motion: tuple[float, float] = (3.0, 10.0)

    def __post_init__(self):
        if not (0.0 <= self.warm_fraction and 0.0 <= self.near_fraction and self.warm_fraction + self.near_fraction <= 1.0):
            raise ValueError(f"data.warm_fraction and data.near_fraction must be >= 0 with a sum <= 1, got {self.warm_fraction} + {self.near_fraction}")
        if not 0.0 <= self.near_scale < 1.0 or self.near_sigma < 0.0:
            raise ValueError(f"data.near_scale must be in [0, 1) and data.near_sigma >= 0, got {self.near_scale}, {self.near_sigma}")
        if not 0.0 <= self.still_fraction <= 1.0:
            raise ValueError(f"data.still_fraction must be in [0, 1], got {self.still_fraction}")
        if self.still_fraction > 0 and self.real_fraction <= 0:
            raise ValueError("data.still_fraction > 0 needs data.real_fraction > 0 (still pairs are made from the real bank's frames)")
        if len(self.still_motion) != 2 or min(self.still_motion) < 0:
            raise ValueError(f"data.still_motion must be (forward m, yaw deg), both >= 0, got {self.still_motion}")
        if not 0.0 <= self.real_fraction <= 1.0:
            raise ValueError(f"data.real_fraction must be in [0, 1], got {self.real_fraction}")
        if self.real_fraction > 0 and not self.real_bank:
            raise ValueError("data.real_fraction > 0 needs data.real_bank (a directory written by train/make_real_bank.py)")
        if self.source not in ("pairs", "synth", "mix", "bank"):
            raise ValueError(f"data.source must be pairs, synth, mix or bank, got {self.source!r}")
        if self.source == "bank" and not self.bank:
            raise ValueError("data.source 'bank' needs data.bank (a directory written by train/render_bank.py)")
        if self.height % 8 or self.width % 8:
            raise ValueError(f"data.height and data.width must be divisible by 8, got {self.height}x{self.width}")
        if len(self.presets) != len(self.preset_weights):
            raise ValueError("data.presets and data.preset_weights must have the same length")
        unknown = [p for p in self.presets if p not in PRESETS]
        if unknown:
            raise ValueError(f"unknown preset(s) {unknown}; known: {list(PRESETS)}")


@dataclasses.dataclass(frozen=True)
class BALossConfig:
    """DROID-SLAM's losses through bundle adjustment (:mod:`jaxloc.net._ba_loss`), added
    to the flow loss as ``weight × ba_loss``; 0 = off. Needs ``data.source: bank``.

    - `windows`: windows per step; `frames`: frames per window (stride 1..`max_stride`
      clip frames); `radius`: temporal edges span at most this many frames.
    - `iters`: update iterations, each followed by `ba_iters` Gauss–Newton steps.
    - `loss_weights`: (pose, residual, flow) — DROID's (10, 0.01, 0.05).
    - `photo_weights`: (photometric, stereo, smoothness, confidence) — the label-free
      losses of the BA's solution (:mod:`jaxloc.net._photo`: SSIM + L1 with the minimum
      over sources and auto-masking, left–right on the stereo edge, edge-aware
      smoothness, the confidence's ``c·e − λ log c``); all 0 = off. With `loss_weights`
      (0, r, 0) the window's losses need no labels at all.
    - Where BA starts: the truth's motion from frame 0 scaled by U(`speed_scale`), plus
      N(0, `trans_sigma`) m and N(0, `rot_sigma`) rad per axis; inverse depth constant
      (the median of the window's ground truth).
    - `val_windows`: held-out windows per preset for validation; the best checkpoint's
      score adds ``val_pose_weight × val_ba_pose_t`` (m) to the two EPEs (px).
    """

    weight: float = 0.0
    windows: int = 1
    frames: int = 4
    radius: int = 2
    max_stride: int = 2
    iters: int = 3
    ba_iters: int = 2
    loss_weights: tuple[float, float, float] = (10.0, 0.01, 0.05)
    photo_weights: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    speed_scale: tuple[float, float] = (0.6, 1.4)
    trans_sigma: float = 0.1
    rot_sigma: float = 0.01
    val_windows: int = 8
    val_pose_weight: float = 10.0

    def __post_init__(self):
        if any(w < 0 for w in self.photo_weights):
            raise ValueError(f"ba.photo_weights must be >= 0, got {self.photo_weights}")
        if self.weight < 0 or self.windows < 1 or self.frames < 2 or self.radius < 1 or self.iters < 1 or self.ba_iters < 1:
            raise ValueError("ba: weight >= 0, windows >= 1, frames >= 2, radius >= 1, iters >= 1, ba_iters >= 1 required")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """`jaxloc train` configuration (``configs/train_*.yaml``)."""

    seed: int = 0
    steps: int = 3000
    batch: int = 6
    iters: int = 5
    gamma: float = 0.8
    conf_weight: float = 1.0
    lr: float = 4e-4
    weight_decay: float = 1e-4
    warmup: int = 100
    final_lr_fraction: float = 0.05
    clip_norm: float = 1.0
    log_every: int = 10
    val_every: int = 200
    val_pairs: int = 16
    checkpoint_every_s: float = 180.0
    name: str = "small"
    net: NetConfig = NetConfig()
    data: DataConfig = DataConfig()
    ba: BALossConfig = BALossConfig()

    def __post_init__(self):
        if self.ba.weight > 0 and self.data.source != "bank":
            raise ValueError("ba.weight > 0 needs data.source: bank (windows with ground-truth poses and depth)")


def _draw_pair(rng: np.random.Generator, d: DataConfig, kind: str | None = None, preset: str | None = None):
    w = np.asarray(d.preset_weights, float)
    preset = preset or d.presets[int(rng.choice(len(d.presets), p=w / w.sum()))]
    kind = kind or ("stereo" if rng.uniform() < d.stereo_fraction else "motion")
    return sample_pair(rng, d.height, d.width, kind, preset, d.max_disparity, d.max_motion, d.max_objects)


_SAMPLERS: dict = {}
_BANKS: dict = {}


def _bank(d: DataConfig, split: str, real: bool = False):
    """The training or validation part of the rendered (or the `real`) clip bank,
    opened once per process."""
    from jaxloc.synth import ClipBank

    root, n_val = (d.real_bank, max(d.bank_val_clips // 4, 1)) if real else (d.bank, d.bank_val_clips)
    key = (root, split)
    if key not in _BANKS:
        n = len(ClipBank(root).files)
        if n <= n_val:
            raise JaxlocError(root, f"bank has {n} clips, not more than the {n_val} held out for validation")
        cut = n - n_val
        _BANKS[key] = ClipBank(root, indices=range(cut) if split == "train" else range(cut, n), size=(d.height, d.width))
    return _BANKS[key]


def _pick_real(d: DataConfig, rng: np.random.Generator) -> bool:
    return d.real_fraction > 0 and rng.uniform() < d.real_fraction


def _bank_pairs(d: DataConfig, n: int, rng: np.random.Generator, split: str = "train"):
    w = np.asarray(d.preset_weights, float)
    out = []
    for _ in range(n):
        real = _pick_real(d, rng)
        bank = _bank(d, split, real=real)
        preset = d.presets[int(rng.choice(len(d.presets), p=w / w.sum()))]
        kind = "stereo" if rng.uniform() < d.stereo_fraction else "motion"
        if real and kind == "motion" and d.still_fraction > 0 and rng.uniform() < d.still_fraction:
            kind = "still"
        out.append(bank.pair(rng, kind, preset, d.bank_max_gap, d.still_motion))
    return out



def _clip_pairs(cfg: TrainConfig, step: int, n: int, rng: np.random.Generator):
    """`n` temporal pairs (GT flow with occlusions and moving vehicles) from rendered
    rain-city clips of :class:`jaxloc.synth.ClipSampler` (all presets, moving objects on)."""
    from jaxloc.net._pairs import FlowPair
    from jaxloc.image import WEATHER_PRESETS
    from jaxloc.synth import ClipSampler, SamplerConfig

    d = cfg.data
    key = (cfg.seed, d.height, d.width)
    if key not in _SAMPLERS:
        _SAMPLERS[key] = ClipSampler(
            SamplerConfig(height=d.height, width=d.width, n_frames=3, presets=tuple(WEATHER_PRESETS), moving_objects=True), seed=cfg.seed
        )
    sampler = _SAMPLERS[key]
    out = []
    for k in range(n):
        clip = sampler.sample(step * n + k)
        i, j = (0, int(rng.integers(1, clip.n_frames))) if rng.uniform() < 0.5 else (int(rng.integers(1, clip.n_frames)), 0)
        flow, valid = clip.flow(i, j)
        out.append(FlowPair(clip.images[i, 0].astype(np.float32), clip.images[j, 0].astype(np.float32), flow, valid))
    return out


def make_batch(cfg: TrainConfig, step: int) -> dict[str, np.ndarray]:
    """The (deterministic) training batch of `step` as NumPy arrays."""
    rng = np.random.default_rng([cfg.seed, step])
    d = cfg.data
    frac = int(round(d.synth_fraction * cfg.batch))
    n_synth = {"pairs": 0, "synth": cfg.batch, "mix": frac, "bank": frac}[d.source]
    pairs = [_draw_pair(rng, d) for _ in range(cfg.batch - n_synth)]
    if n_synth and d.source == "bank":
        pairs += _bank_pairs(d, n_synth, rng)
    elif n_synth:
        pairs += _clip_pairs(cfg, step, n_synth, rng)
    flow = np.stack([p.flow for p in pairs])
    valid = np.stack([p.valid for p in pairs])
    out = {
        "image1": np.stack([p.image1 for p in pairs]),
        "image2": np.stack([p.image2 for p in pairs]),
        "flow": flow,
        "valid": valid,
        "step_fraction": rng.uniform(d.step_fraction_min, 1.0, cfg.batch).astype(np.float32),
        "init_flow8": warm_start(rng, flow, valid, d.warm_fraction, d.warm_scale, (d.near_fraction, d.near_scale, d.near_sigma)),
    }
    if cfg.ba.weight > 0:
        out["windows"] = make_windows(cfg, rng, cfg.ba.windows)
    return out


def make_windows(
    cfg: TrainConfig, rng: np.random.Generator, n: int, preset: str | None = None, split: str = "train", real: bool | None = None
) -> dict[str, np.ndarray]:
    """`n` BA training windows (fields of :class:`jaxloc.net._ba_loss.Windows`), each from
    the real bank with probability ``data.real_fraction`` (`real`: always / never)."""
    d = cfg.data
    presets = (preset,) if preset else d.presets
    weights = None if preset else d.preset_weights
    if real is not None or d.real_fraction <= 0:
        return bank_windows(_bank(d, split, real=bool(real)), rng, n, cfg.ba, presets, weights)
    parts = [bank_windows(_bank(d, split, real=_pick_real(d, rng)), rng, 1, cfg.ba, presets, weights) for _ in range(n)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def bank_windows(bank, rng: np.random.Generator, n: int, b: BALossConfig, presets: tuple[str, ...], preset_weights=None) -> dict[str, np.ndarray]:
    """`n` windows of a :class:`jaxloc.synth.ClipBank` in weather drawn from `presets`
    (by `preset_weights`, default uniform), started as `b` says: a dict of the fields of
    :class:`jaxloc.net._ba_loss.Windows` (NumPy)."""
    from jaxloc.net._ba_loss import perturb_poses, pool_invdepth

    w = np.ones(len(presets)) if preset_weights is None else np.asarray(preset_weights, float)
    pick = lambda: presets[0] if len(presets) == 1 else presets[int(rng.choice(len(presets), p=w / w.sum()))]  # noqa: E731
    ws = [bank.window(rng, b.frames, pick(), b.max_stride) for _ in range(n)]
    pooled = [pool_invdepth(x.invdepth, x.valid, x.static) for x in ws]
    init = [float(np.median(i[m > 0])) if (m > 0).any() else 0.1 for i, m in pooled]
    return {
        "left": np.stack([x.left for x in ws]),
        "right": np.stack([x.right for x in ws]),
        "photo_left": np.stack([x.left_clear for x in ws]),
        "photo_right": np.stack([x.right_clear for x in ws]),
        "T_gt": np.stack([x.T_world_cam for x in ws]),
        "T_init": np.stack([perturb_poses(rng, x.T_world_cam, b.trans_sigma, b.rot_sigma, b.speed_scale) for x in ws]),
        "invdepth8": np.stack([p[0] for p in pooled]),
        "mask8": np.stack([p[1] for p in pooled]),
        "intrinsics": np.stack([x.intrinsics for x in ws]),
        "baseline": np.asarray([x.baseline for x in ws], np.float32),
        "invdepth_init": np.asarray(init, np.float32),
    }


def warm_start(
    rng: np.random.Generator, flow: np.ndarray, valid: np.ndarray, fraction: float, scale=(0.3, 1.9), near=(0.0, 0.1, 0.05)
) -> np.ndarray:
    """Initial 1/8-resolution flow per pair: zero, or (`fraction` of pairs) the block-mean
    ground truth scaled by U(`scale`) and shifted (N(0, 0.5) for the pair, N(0, 0.25) per
    block), or (``near[0]`` of pairs) the block-mean ground truth scaled by U(1 ∓
    ``near[1]``) plus N(0, ``near[2]``) per block. Blocks without valid pixels take the
    pair's mean. With ``near[0] = 0`` the draws are those of the wide starts alone."""
    B, H, W, _ = flow.shape
    s = 8
    near_fraction, near_scale, near_sigma = near
    out = np.zeros((B, H // s, W // s, 2), np.float32)
    for b in range(B):
        u = rng.uniform()
        if u >= fraction + near_fraction:
            continue
        v = valid[b].reshape(H // s, s, W // s, s).astype(np.float32)
        f = (flow[b] * valid[b][..., None]).reshape(H // s, s, W // s, s, 2)
        n = v.sum((1, 3))
        mean_all = (flow[b][valid[b]].mean(0) if valid[b].any() else np.zeros(2)) / s
        blk = np.where(n[..., None] > 0, f.sum((1, 3)) / np.maximum(n, 1)[..., None] / s, mean_all)
        if u < fraction:
            out[b] = blk * rng.uniform(*scale) + rng.normal(0, 0.5, 2) + rng.normal(0, 0.25, blk.shape)
        else:
            out[b] = blk * rng.uniform(1.0 - near_scale, 1.0 + near_scale) + rng.normal(0, near_sigma, blk.shape)
    return out.astype(np.float32)


def validation_pairs(cfg: DataConfig, n: int, preset: str, seed: int = 10_000, real: bool = False):
    """`n` held-out pairs (half stereo, half motion) of `preset`, fixed seeds ``seed + i``
    (from the held-out clips of the bank when the data source is "bank"; of the real
    bank with `real`)."""
    out = []
    if cfg.source == "bank" or real:
        for i in range(n):
            rng = np.random.default_rng([seed, PRESETS.index(preset), i, int(real)])
            out.append(_bank(cfg, "val", real=real).pair(rng, KINDS[i % 2], preset, cfg.bank_max_gap))
        return out
    for i in range(n):
        rng = np.random.default_rng([seed, PRESETS.index(preset), i])
        out.append(sample_pair(rng, cfg.height, cfg.width, KINDS[i % 2], preset, cfg.max_disparity, cfg.max_motion, cfg.max_objects))
    return out


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """AdamW with linear warm-up, cosine decay and global-norm clipping."""
    sched = optax.warmup_cosine_decay_schedule(
        0.0, cfg.lr, max(cfg.warmup, 1), max(cfg.steps, cfg.warmup + 1), end_value=cfg.lr * cfg.final_lr_fraction
    )
    return optax.chain(optax.clip_by_global_norm(cfg.clip_norm), optax.adamw(sched, weight_decay=cfg.weight_decay))


def make_train_step(cfg: TrainConfig, optim: optax.GradientTransformation):
    """Jitted ``step(model, opt_state, batch) -> (model, opt_state, metrics)``."""

    def loss_fn(model, batch: Batch, windows):
        loss, metrics = flow_losses(model, batch, cfg.iters, cfg.gamma, cfg.conf_weight)
        if windows is not None:
            l_ba, m_ba = _ba_loss(model, cfg.ba, windows)
            metrics = {**metrics, **m_ba, "flow_loss": loss, "ba_loss": l_ba}
            loss = loss + cfg.ba.weight * l_ba
            metrics["loss"] = loss
        return loss, metrics

    @eqx.filter_jit
    def step(model, opt_state, batch: Batch, windows=None):
        (loss, metrics), grads = eqx.filter_value_and_grad(loss_fn, has_aux=True)(model, batch, windows)
        params, static = eqx.partition(model, eqx.is_array)
        updates, new_state = optim.update(grads, opt_state, params)
        grad_norm = optax.tree.norm(grads)
        # One non-finite batch (a degenerate BA window, a NaN in one lookup) would turn every
        # weight and Adam moment into NaN through the clipped update; such a step is skipped
        # and counted instead, so the run goes on from the last finite weights. Selected
        # here rather than with optax.apply_if_finite, which wraps the optimiser state: the
        # checkpoints written before would no longer resume.
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, old)
        model = eqx.combine(keep(eqx.apply_updates(params, updates), params), static)
        opt_state = keep(new_state, opt_state)
        metrics["grad_norm"] = grad_norm
        metrics["skipped"] = 1.0 - finite.astype(jnp.float32)
        return model, opt_state, metrics

    return step


def _ba_loss(model, b: BALossConfig, windows):
    from jaxloc.net._ba_loss import ba_losses

    return ba_losses(
        model, windows, n_frames_radius=b.radius, n_iters=b.iters, ba_iters=b.ba_iters, weights=b.loss_weights, photo_weights=b.photo_weights
    )


def _to_windows(w: dict[str, np.ndarray]):
    from jaxloc.net._ba_loss import Windows

    return Windows(**{k: jnp.asarray(v) for k, v in w.items()})


def _to_batch(b: dict[str, np.ndarray]):
    """``(Batch, Windows or None)`` of a :func:`make_batch` dict."""
    windows = _to_windows(b["windows"]) if "windows" in b else None
    return Batch(**{k: jnp.asarray(v) for k, v in b.items() if k != "windows"}), windows


class _Prefetch:
    """Generates the batches of steps start..end-1 in a background thread, in order."""

    def __init__(self, cfg: TrainConfig, start: int, end: int, depth: int = 3):
        self.q: queue.Queue = queue.Queue(depth)
        self.t = threading.Thread(target=self._run, args=(cfg, start, end), daemon=True)
        self.t.start()

    def _run(self, cfg, start, end):
        for s in range(start, end):
            try:
                self.q.put((s, make_batch(cfg, s)))
            except Exception as e:  # surface in the main thread
                self.q.put((s, e))
                return

    def get(self):
        s, b = self.q.get()
        if isinstance(b, Exception):
            raise b
        return s, b


def _save_checkpoint(out: pathlib.Path, model, opt_state, step: int, extra: dict[str, Any]) -> None:
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, (model, opt_state))
    atomic_write_bytes(out / "checkpoint.eqx", buf.getvalue())
    atomic_write_text(out / "checkpoint.json", json.dumps({"step": step, **extra}, indent=2) + "\n")


def _plot(out: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines() if l.strip()]
    tr = [r for r in rows if r.get("kind") == "train"]
    va = [r for r in rows if r.get("kind") == "val"]
    ba = [r for r in va if "val_clear_ba_pose_t" in r]
    fig, ax = plt.subplots(1, 3 if ba else 2, figsize=(15 if ba else 10, 3.5))
    if ba:  # BA training: relative-pose error after the network + BA on held-out windows
        for key in ("val_clear_ba_pose_t", "val_heavy_rain_ba_pose_t"):
            ax[2].plot([r["step"] for r in ba], [r[key] for r in ba], marker="o", label=key + " (m)")
    if tr:
        s = [r["step"] for r in tr]
        ax[0].plot(s, [r["loss"] for r in tr], lw=0.8, label="loss")
        ax[0].plot(s, [r["epe"] for r in tr], lw=0.8, label="train EPE (px)")
    for key in ("val_clear_epe", "val_heavy_rain_epe"):
        if va:
            ax[1].plot([r["step"] for r in va], [r[key] for r in va], marker="o", label=key)
    for a in ax:
        a.set_xlabel("step")
        a.set_yscale("log")
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out / "loss.png", buf.getvalue())


_ba_val = eqx.filter_jit(lambda model, b, w: _ba_loss(model, b, w)[1])


def validation_windows(cfg: TrainConfig, preset: str, seed: int = 10_000):
    """Held-out BA windows of `preset` (fixed seed, the bank's validation clips), or None."""
    if cfg.ba.weight <= 0 or cfg.ba.val_windows <= 0:
        return None
    rng = np.random.default_rng([seed, PRESETS.index(preset), 7])
    return _to_windows(make_windows(cfg, rng, cfg.ba.val_windows, preset, split="val", real=False))


def _validate(model, cfg: TrainConfig, val: dict[str, list], val_windows: dict | None = None) -> dict[str, float]:
    from jaxloc.net._model import predict_flow

    res = {}
    for preset, win in (val_windows or {}).items():
        if win is not None:
            m = _ba_val(model, cfg.ba, win)
            res[f"val_{preset}_ba_pose_t"] = float(m["ba_pose_t"])
            res[f"val_{preset}_ba_pose_t0"] = float(m["ba_pose_t0"])
    for preset, pairs in val.items():
        i1 = jnp.asarray(np.stack([p.image1 for p in pairs]))
        i2 = jnp.asarray(np.stack([p.image2 for p in pairs]))
        flow, conf, _ = predict_flow(model, i1, i2, cfg.iters)
        gt = np.stack([p.flow for p in pairs])
        v = np.stack([p.valid for p in pairs])
        epe = np.linalg.norm(np.asarray(flow) - gt, axis=-1)
        res[f"val_{preset}_epe"] = float(epe[v].mean())
        res[f"val_{preset}_conf"] = float(np.asarray(conf).mean())
    return res


def train(
    cfg: TrainConfig,
    out: str | os.PathLike,
    resume: bool = False,
    init_from: str | os.PathLike | None = None,
    command: str = "",
    progress: bool = True,
    max_seconds: float | None = None,
) -> dict[str, Any]:
    """Train (or resume) into run directory `out`; returns the final metrics.

    `resume` continues from ``out/checkpoint.eqx`` (same config required); `init_from`
    starts from a weights file instead of random initialisation; `max_seconds` stops
    early (after a checkpoint) so a long run can be split into several invocations.
    """
    from tqdm import tqdm

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    optim = make_optimizer(cfg)
    model = CorrespondenceNet(cfg.net, jax.random.PRNGKey(cfg.seed))
    if init_from is not None:
        loaded, _ = load_weights(init_from)
        if loaded.cfg == cfg.net:
            model = loaded
        else:
            # Wider encoders start from the trained network, computing the same outputs;
            # the new channels' incoming weights are the seed's initialisation (`model`).
            try:
                model = widen(loaded, model)
            except ValueError as e:
                raise JaxlocError(init_from, f"network config {loaded.cfg} differs from the training config's {cfg.net}: {e}") from None
            print(f"jaxloc train: encoders widened {tuple(loaded.cfg.encoder_dims)} -> {tuple(cfg.net.encoder_dims)}", file=sys.stderr)
    opt_state = optim.init(eqx.filter(model, eqx.is_array))
    start = 0
    best = {"val_epe": float("inf"), "step": -1}
    ck = out / "checkpoint.eqx"
    if resume:
        if not ck.is_file():
            raise JaxlocError(ck, "no checkpoint to resume from")
        saved = json.loads((out / "checkpoint.json").read_text())
        # read back through the config class: a field added since, at its default, is the same config
        try:
            same = config_from_dict(TrainConfig, saved.get("config") or {}, str(out / "checkpoint.json")) == cfg
        except (JaxlocError, ValueError):  # unreadable, or a value the config class now refuses
            same = False
        if not same:
            raise JaxlocError(out / "checkpoint.json", "checkpoint was written with a different config; resume with the run's config.yaml")
        try:
            with open(ck, "rb") as f:
                model, opt_state = eqx.tree_deserialise_leaves(f, (model, opt_state))
        except Exception as e:
            raise JaxlocError(ck, f"corrupt checkpoint: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        start = int(saved["step"])
        best = saved.get("best", best)
    elif ck.exists():
        raise JaxlocError(out, "run directory already has a checkpoint; pass --resume or choose another --out")
    dump_config(cfg, out / "config.yaml")
    print(f"jaxloc train: seed={cfg.seed} steps={start}->{cfg.steps} out={out}", file=sys.stderr)

    step_fn = make_train_step(cfg, optim)
    vcfg = cfg.data
    val = {p: validation_pairs(vcfg, cfg.val_pairs, p) for p in ("clear", "heavy_rain")}
    if vcfg.real_fraction > 0:  # the real bank's held-out clips, scored beside the city's
        val.update({f"real_{p}": validation_pairs(vcfg, cfg.val_pairs, p, real=True) for p in ("clear", "heavy_rain")})
    val_windows = {p: validation_windows(cfg, p) for p in ("clear", "heavy_rain")}
    log = open(out / "log.jsonl", "a", encoding="utf-8")
    prefetch = _Prefetch(cfg, start, cfg.steps)
    t_start = time.time()
    t_ck = time.time()
    extra = lambda: {"config": config_to_dict(cfg), "best": best, "command": command}
    bar = tqdm(total=cfg.steps, initial=start, disable=not progress, dynamic_ncols=True, file=sys.stderr)
    metrics: dict[str, Any] = {}
    step = start
    ema = None
    skipped = jnp.zeros((), jnp.int32)  # summed on the device: no wait for each step to end
    try:
        while step < cfg.steps:
            s, b = prefetch.get()
            model, opt_state, m = step_fn(model, opt_state, *_to_batch(b))
            step = s + 1
            skipped = skipped + (m.pop("skipped") > 0)
            if step % cfg.log_every == 0 or step == cfg.steps:
                m = {k: float(v) for k, v in m.items()}
                if np.isfinite(m["loss"]):
                    ema = m if ema is None else {k: 0.9 * ema[k] + 0.1 * m[k] for k in m}
                m["skipped_steps"] = int(skipped)  # non-finite steps skipped so far in this invocation
                log.write(json.dumps({"kind": "train", "step": step, "time_s": round(time.time() - t_start, 1), **m}) + "\n")
                log.flush()
                if ema is not None:
                    bar.set_postfix(loss=f"{ema['loss']:.3f}", epe=f"{ema['epe']:.2f}", conf=f"{ema['conf_mean']:.2f}")
            bar.update(step - bar.n)
            if step % cfg.val_every == 0 or step == cfg.steps:
                v = _validate(model, cfg, val, val_windows)
                v["step"] = step
                log.write(json.dumps({"kind": "val", **v}) + "\n")
                log.flush()
                score = v["val_clear_epe"] + v["val_heavy_rain_epe"]
                if "val_real_clear_epe" in v:
                    score += v["val_real_clear_epe"] + v["val_real_heavy_rain_epe"]
                if "val_clear_ba_pose_t" in v:  # BA training: the pose error counts too
                    score += cfg.ba.val_pose_weight * (v["val_clear_ba_pose_t"] + v["val_heavy_rain_ba_pose_t"]) / 2
                if score < best["val_epe"]:
                    best = {"val_epe": score, "step": step, **v}
                    save_weights(
                        out / "best.eqx",
                        model,
                        {"name": cfg.name, "steps": step, "seed": cfg.seed, "metrics": v, "train_config": config_to_dict(cfg), "command": command},
                    )
                _plot(out)
            timeout = max_seconds is not None and time.time() - t_start > max_seconds
            if time.time() - t_ck > cfg.checkpoint_every_s or step == cfg.steps or timeout:
                _save_checkpoint(out, model, opt_state, step, extra())
                t_ck = time.time()
                if timeout:
                    break
        metrics = {"step": step, "best": best}
    except KeyboardInterrupt:
        _save_checkpoint(out, model, opt_state, step, extra())
        raise
    finally:
        bar.close()
        log.close()
    save_weights(out / "last.eqx", model, {"name": cfg.name, "steps": step, "seed": cfg.seed, "train_config": config_to_dict(cfg), "command": command})
    if (out / "log.jsonl").stat().st_size:
        _plot(out)
    return metrics
