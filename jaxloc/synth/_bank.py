"""A clip bank: rain-city clips rendered once to disk, then drawn from many times.

The renderer costs about a second per clip on a CPU, far more than a training step
wants to wait, so training on rendered cities renders a bank of clear clips once
(resumable, one ``clip_NNNNN.npz`` per clip) and draws pairs from it: any two frames of
a clip (temporal edges of different lengths, both directions) or the left/right pair
of one frame (stereo edge), with the weather applied per pair on the fly — the same
clip serves every preset, with fresh drops, streaks and noise each time.

```python
render_bank("runs/bank96", n_clips=400, seed=1, height=96, width=320)
bank = ClipBank("runs/bank96")
pair = bank.pair(np.random.default_rng(0), kind="motion", preset="heavy_rain")
```
"""

from __future__ import annotations

import collections
import io
import os
import pathlib
import sys

import jax.numpy as jnp
import numpy as np

from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_bytes
from jaxloc.synth._sampler import Clip, ClipSampler, SamplerConfig, gt_flow

__all__ = ["render_bank", "write_clip", "ClipBank", "BankPair", "BankWindow", "BANK_KINDS"]

BANK_KINDS = ("stereo", "motion", "still")

_KEYS = ("images", "T_world_cam", "invdepth", "valid", "intrinsics", "baseline", "dynamic_id", "T_world_obj", "times", "frame_index", "facing")


def _clip_path(root: pathlib.Path, i: int) -> pathlib.Path:
    return root / f"clip_{i:05d}.npz"


def render_bank(
    out: str | os.PathLike,
    n_clips: int,
    seed: int,
    height: int = 96,
    width: int = 320,
    n_frames: int = 8,
    frame_gap: tuple[int, int] = (1, 2),
    cities: int = 8,
    progress: bool = True,
) -> pathlib.Path:
    """Render clips ``0..n_clips-1`` of a clear-weather :class:`ClipSampler` into `out`.

    Existing clip files are kept, so an interrupted bank resumes where it stopped.
    Images are stored as 8-bit (what a camera delivers), inverse depth as float32.
    """
    from tqdm import tqdm

    root = pathlib.Path(out)
    root.mkdir(parents=True, exist_ok=True)
    cfg = SamplerConfig(height=height, width=width, n_frames=n_frames, frame_gap=frame_gap, presets=("clear",), cities=cities)
    sampler = ClipSampler(cfg, seed)
    todo = [i for i in range(n_clips) if not _clip_path(root, i).is_file()]
    for i in tqdm(todo, disable=not progress, desc="bank", file=sys.stderr, dynamic_ncols=True):
        c = sampler.sample(i)
        write_clip(
            root, i, images=c.images, T_world_cam=c.T_world_cam, invdepth=c.invdepth, valid=c.valid,
            intrinsics=c.intrinsics, baseline=c.baseline, dynamic_id=c.dynamic_id, T_world_obj=c.T_world_obj,
            times=c.times, frame_index=c.frame_index, facing=c.facing,
        )  # fmt: skip
    return root


def write_clip(root: str | os.PathLike, index: int, *, images, T_world_cam, invdepth, valid, intrinsics, baseline,
               dynamic_id, T_world_obj, times, frame_index, facing) -> pathlib.Path:  # fmt: skip
    """Write clip `index` of a bank (atomically): F frames of a rectified stereo rig.

    `images` (F, 2, H, W) in [0, 1] (stored as 8 bit), `T_world_cam` (F, 4, 4),
    `invdepth` (F, H, W) 1/m and `valid` (F, H, W) where it holds, `intrinsics` (4,) fx
    fy cx cy, `baseline` m, `dynamic_id` (F, H, W) (-1 static, else a moving object's
    slot in `T_world_obj` (F, M, 4, 4)), `times` (F,) s, `frame_index` (F,) the frames'
    numbers in their sequence, `facing` (F,) sun facing in [0, 1] (weather flare).
    Rendered and real clips (``train/make_real_bank.py``) share this format.
    """
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        images=np.round(np.clip(images, 0, 1) * 255).astype(np.uint8),
        T_world_cam=T_world_cam, invdepth=invdepth, valid=valid, intrinsics=intrinsics,
        baseline=np.float32(baseline), dynamic_id=np.asarray(dynamic_id).astype(np.int8), T_world_obj=T_world_obj,
        times=times, frame_index=frame_index, facing=facing,
    )  # fmt: skip
    path = _clip_path(pathlib.Path(root), index)
    atomic_write_bytes(path, buf.getvalue())
    return path


class BankPair:
    """A drawn pair: ``image1``/``image2`` (H, W) float32 in [0, 1], ``flow`` (H, W, 2) px
    from 1 to 2, ``valid`` (H, W) bool; the same fields as :class:`jaxloc.net.FlowPair`."""

    __slots__ = ("image1", "image2", "flow", "valid")

    def __init__(self, image1, image2, flow, valid):
        self.image1, self.image2, self.flow, self.valid = image1, image2, flow, valid


class BankWindow:
    """F consecutive stereo frames of one clip (a BA window): ``left``/``right`` (F, H, W)
    float32 in [0, 1] (weather applied), ``T_world_cam`` (F, 7) wxyz_xyz, ``invdepth``
    (F, H, W) 1/m, ``valid`` (F, H, W) (has depth), ``static`` (F, H, W) (not on a moving
    vehicle), ``intrinsics`` (4,) fx fy cx cy, ``baseline`` (m), ``left_clear`` /
    ``right_clear`` the same frames before the weather (what label-free losses compare)."""

    __slots__ = ("left", "right", "T_world_cam", "invdepth", "valid", "static", "intrinsics", "baseline", "left_clear", "right_clear")

    def __init__(self, left, right, T_world_cam, invdepth, valid, static, intrinsics, baseline, left_clear, right_clear):
        self.left, self.right, self.T_world_cam, self.invdepth = left, right, T_world_cam, invdepth
        self.valid, self.static, self.intrinsics, self.baseline = valid, static, intrinsics, baseline
        self.left_clear, self.right_clear = left_clear, right_clear


class ClipBank:
    """Read side of a bank written by :func:`render_bank` (clips cached in memory, LRU).

    `size` (H, W): the size drawn pairs and windows have. Clips larger than it are drawn
    as a random crop of that size, the same for every frame and both cameras of a draw,
    with the principal point moved by the crop's offset. A bank stored at twice the
    working size and drawn this way shows the network the pixel motions, disparities and
    texture scale of the doubled resolution at the cost of the working one (one network
    for both: the VO's other resolution). None or the clips' own size: no crop, no draw
    from the generator (banks at the working size draw exactly as before).
    """

    def __init__(self, root: str | os.PathLike, cache: int = 512, indices: range | None = None, size: tuple[int, int] | None = None):
        self.root = pathlib.Path(root)
        self.size = None if size is None else (int(size[0]), int(size[1]))
        files = sorted(self.root.glob("clip_*.npz"))
        if not files:
            raise JaxlocError(self.root, "no clip_*.npz files: render the bank first (train/render_bank.py)")
        self.files = files if indices is None else [files[i] for i in indices if i < len(files)]
        if not self.files:
            raise JaxlocError(self.root, f"no clips in the index range {indices}")
        self._cache: collections.OrderedDict[int, dict] = collections.OrderedDict()
        self._size = cache

    def __len__(self) -> int:
        return len(self.files)

    def clip(self, k: int) -> dict[str, np.ndarray]:
        """The arrays of clip ``k`` (images as float32 in [0, 1])."""
        if k in self._cache:
            self._cache.move_to_end(k)
            return self._cache[k]
        try:
            with np.load(self.files[k]) as z:
                d = {key: z[key] for key in _KEYS}
        except Exception as e:
            raise JaxlocError(self.files[k], f"unreadable bank clip ({type(e).__name__}: {e})") from None
        d["images"] = d["images"].astype(np.float32) / 255.0
        d["dynamic_id"] = d["dynamic_id"].astype(np.int32)
        self._cache[k] = d
        if len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return d

    def _draw(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A clip drawn at random, cropped to `size` where it is larger."""
        d, crop = self._pick(rng)
        return d if crop is None else _crop(d, *crop)

    def _pick(self, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], tuple[int, int, int, int] | None]:
        """A clip drawn at random and the crop (y0, x0, h, w) of `size` drawn in it (None:
        no crop)."""
        d = self.clip(int(rng.integers(len(self))))
        H, W = d["images"].shape[-2:]
        if self.size is None or self.size == (H, W):
            return d, None
        h, w = self.size
        if h > H or w > W:
            raise JaxlocError(self.root, f"clips are {H}x{W}, smaller than the {h}x{w} drawn from them")
        y0, x0 = int(rng.integers(H - h + 1)), int(rng.integers(W - w + 1))
        return d, (y0, x0, h, w)

    def pair(
        self, rng: np.random.Generator, kind: str, preset: str, max_gap_frames: int = 8, still_motion: tuple[float, float] = (3.0, 10.0)
    ) -> BankPair:
        """Draw one pair of `kind` ("stereo", "motion" or "still") in weather `preset`.

        Temporal pairs span up to `max_gap_frames` camera frames, either direction.
        Stereo pairs are left → right with flow ``(-f b ρ, 0)`` (valid: a surface whose
        match lies inside the right image; occlusion in the right view is not modelled).
        "still" pairs are one left image and its rendering from a camera moved by
        :func:`jaxloc.synth.sample_motion` (`still_motion`: the largest forward travel in m
        and yaw in degrees), with the flow its depth induces as the exact label
        (:func:`jaxloc.synth.still_pair`), made at the clip's size and then cropped, so
        a turn brings in real texture from outside the crop.
        """
        if kind not in BANK_KINDS:
            raise ValueError(f"kind must be one of {BANK_KINDS}, got {kind!r}")
        if kind == "still":
            return _still(self, rng, preset, still_motion)
        d = self._draw(rng)
        n = d["images"].shape[0]
        fx = float(d["intrinsics"][0])
        if kind == "stereo":
            i = int(rng.integers(n))
            frames = np.array([i])
            disp = fx * float(d["baseline"]) * d["invdepth"][i]
            W = disp.shape[1]
            xs = np.arange(W, dtype=np.float32)[None, :]
            flow = np.stack([-disp, np.zeros_like(disp)], -1).astype(np.float32)
            valid = d["valid"][i] & (xs - disp >= 0)
        else:
            fi = d["frame_index"]
            while True:
                i, j = (int(v) for v in rng.choice(n, 2, replace=False))
                if abs(int(fi[j]) - int(fi[i])) <= max_gap_frames:
                    break
            frames = np.array([i, j])
            flow, valid = gt_flow(
                _pinhole(d["intrinsics"]), jnp.asarray(d["T_world_cam"][i]), jnp.asarray(d["T_world_cam"][j]),
                jnp.asarray(d["invdepth"][i]), jnp.asarray(d["invdepth"][j]), jnp.asarray(d["valid"][i]),
                jnp.asarray(d["dynamic_id"][i]), jnp.asarray(d["dynamic_id"][j]),
                jnp.asarray(d["T_world_obj"][i]), jnp.asarray(d["T_world_obj"][j]),
            )
            flow, valid = np.asarray(flow, np.float32), np.asarray(valid)
        left = d["images"][frames, 0]
        right = d["images"][frames, 1]
        if preset != "clear":
            from jaxloc.synth._weather import apply_weather, preset_config

            depth = _weather_depth(d, frames)
            left, right = apply_weather(
                preset_config(preset), int(rng.integers(2**31)), d["frame_index"][frames], d["times"][frames],
                jnp.asarray(left), jnp.asarray(right), d["facing"][frames], jnp.asarray(depth),
            )
            left, right = np.asarray(left, np.float32), np.asarray(right, np.float32)
        if kind == "stereo":
            return BankPair(left[0], right[0], flow, valid)
        return BankPair(left[0], left[1], flow, valid)

    def window(self, rng: np.random.Generator, n_frames: int, preset: str, max_stride: int = 2) -> BankWindow:
        """Draw `n_frames` frames of one clip, evenly spaced (stride 1..`max_stride` clip
        frames), in weather `preset`: the input of a bundle-adjustment training window."""
        return _window(self, rng, n_frames, preset, max_stride)


def _window(bank: "ClipBank", rng: np.random.Generator, n_frames: int, preset: str, max_stride: int = 2) -> BankWindow:
    from jaxloc.geometry import se3_from_matrix

    d = bank._draw(rng)
    n = d["images"].shape[0]
    if n_frames > n:
        raise JaxlocError(bank.root, f"a window of {n_frames} frames needs clips of at least that many (bank has {n})")
    stride = int(rng.integers(1, max(1, min(max_stride, (n - 1) // max(n_frames - 1, 1))) + 1))
    start = int(rng.integers(0, n - (n_frames - 1) * stride))
    frames = start + stride * np.arange(n_frames)
    left, right = d["images"][frames, 0], d["images"][frames, 1]
    left_clear, right_clear = left.astype(np.float32), right.astype(np.float32)
    if preset != "clear":
        from jaxloc.synth._weather import apply_weather, preset_config

        depth = _weather_depth(d, frames)
        left, right = apply_weather(
            preset_config(preset), int(rng.integers(2**31)), d["frame_index"][frames], d["times"][frames],
            jnp.asarray(left), jnp.asarray(right), d["facing"][frames], jnp.asarray(depth),
        )
        left, right = np.asarray(left, np.float32), np.asarray(right, np.float32)
    return BankWindow(
        left.astype(np.float32), right.astype(np.float32),
        np.asarray(se3_from_matrix(jnp.asarray(d["T_world_cam"][frames], jnp.float32)).wxyz_xyz, np.float32),
        d["invdepth"][frames].astype(np.float32), d["valid"][frames], d["dynamic_id"][frames] < 0,  # -1 = static scene, else a vehicle id
        np.asarray(d["intrinsics"], np.float32), np.float32(d["baseline"]), left_clear, right_clear,
    )  # fmt: skip


def _weather_depth(d: dict[str, np.ndarray], frames) -> np.ndarray:
    """Depth (m) of clip `d`'s `frames` for the weather's fog, 0 (sky) where unmeasured."""
    return np.where(d["valid"][frames], 1.0 / np.maximum(d["invdepth"][frames], 1e-6), 0.0).astype(np.float32)


def _crop(d: dict[str, np.ndarray], y0: int, x0: int, h: int, w: int) -> dict[str, np.ndarray]:
    """Clip `d` cropped to rows y0..y0+h, columns x0..x0+w (principal point moved)."""
    out = dict(d)
    for key in ("images", "invdepth", "valid", "dynamic_id"):
        out[key] = d[key][..., y0 : y0 + h, x0 : x0 + w]
    k = np.asarray(d["intrinsics"], np.float32).copy()
    k[2] -= x0
    k[3] -= y0
    out["intrinsics"] = k
    return out


# A still pair's two frames differ in exposure as a real camera's do between frames:
# gain and gamma each exp(N(0, 0.08)), the procedural pairs' figures.
_EXPOSURE_SIGMA = 0.08
_CROP_TRIES = 4


def _still(bank: "ClipBank", rng: np.random.Generator, preset: str, still_motion: tuple[float, float]) -> BankPair:
    from jaxloc.synth._still import sample_motion, still_pair

    d, crop = bank._pick(rng)
    with_depth = np.nonzero(d["valid"].reshape(d["valid"].shape[0], -1).any(1))[0]
    if not len(with_depth):
        raise JaxlocError(bank.root, "a clip has no frame with a measured depth to make a still pair from")
    i = int(with_depth[rng.integers(len(with_depth))])
    T_2_1 = sample_motion(rng, *still_motion)
    image1 = d["images"][i, 0].astype(np.float32)
    sp = still_pair(image1, d["invdepth"][i], d["valid"][i], d["intrinsics"], T_2_1)
    image2 = np.clip(np.exp(rng.normal(0, _EXPOSURE_SIGMA)) * sp.image2, 0, 1) ** np.exp(rng.normal(0, _EXPOSURE_SIGMA))
    flow, valid = sp.flow, sp.valid
    depth1 = _weather_depth(d, i)
    depth2 = sp.depth2
    if crop is not None:
        # Of `_CROP_TRIES` crops (the drawn one first), the one with the fewest holes: a turn
        # or a reversing camera sees beyond the source frame, and inpainting does not
        # make texture there.
        y0, x0, h, w = crop
        H, W = image1.shape
        for _ in range(_CROP_TRIES - 1):
            if not sp.holes[y0 : y0 + h, x0 : x0 + w].any():
                break
            y1, x1 = int(rng.integers(H - h + 1)), int(rng.integers(W - w + 1))
            if sp.holes[y1 : y1 + h, x1 : x1 + w].sum() < sp.holes[y0 : y0 + h, x0 : x0 + w].sum():
                y0, x0 = y1, x1
        ys, xs = np.mgrid[0:H, 0:W]
        tx, ty = np.rint(xs + flow[..., 0]), np.rint(ys + flow[..., 1])
        valid = valid & (tx >= x0) & (tx < x0 + w) & (ty >= y0) & (ty < y0 + h)  # lands inside the crop
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        image1, image2, flow, valid, depth1, depth2 = image1[sl], image2[sl], flow[sl], valid[sl], depth1[sl], depth2[sl]
    left = np.stack([image1, image2]).astype(np.float32)
    if preset != "clear":
        from jaxloc.synth._weather import apply_weather, preset_config

        fi = int(d["frame_index"][i])
        t = float(d["times"][i])
        left, _ = apply_weather(
            preset_config(preset), int(rng.integers(2**31)), np.array([fi, fi + 1]), np.array([t, t + 0.1]),
            jnp.asarray(left), jnp.asarray(left), np.full(2, d["facing"][i]), jnp.asarray(np.stack([depth1, depth2])),
        )  # fmt: skip
        left = np.asarray(left, np.float32)
    return BankPair(left[0], left[1], np.ascontiguousarray(flow, np.float32), np.ascontiguousarray(valid))


def _pinhole(k: np.ndarray):
    from jaxloc.geometry import Pinhole

    return Pinhole(*(float(v) for v in k))
