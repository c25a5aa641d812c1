"""The blur index of a sequence (the paper's Table I sorts sequences by it).

Mean Haar-wavelet BlurExtent (Tong et al. 2004, :mod:`jaxloc.image`) of the left
frames at the sequence's native resolution, as ``jaxloc blur`` computes it, over at
most `max_frames` evenly spaced frames (the mean of a long sequence changes in the third
decimal when thinned; scoring 1500 frames would cost more than some runs). Cached per
sequence as JSON so repeated evaluations do not rescore.
"""

from __future__ import annotations

import hashlib
import json
import math
import pathlib
import warnings

from jaxloc.io import atomic_write_text

__all__ = ["sequence_blur_index"]


def sequence_blur_index(seq_path, cache_dir=None, max_frames: int = 200) -> float:
    """Mean blur extent (0 sharp .. 1 blurred) of a sequence's left frames; NaN if undefined."""
    from jaxloc.data import open_sequence
    from jaxloc.image import blur_index_frames, mean_blur_extent

    p = pathlib.Path(seq_path).resolve()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(p)
    n = len(seq)
    stride = max(1, math.ceil(n / max_frames))
    key = hashlib.sha1(f"{p}|{n}|{float(seq.times[-1]):.6f}|{stride}".encode()).hexdigest()[:16]
    cache = None if cache_dir is None else pathlib.Path(cache_dir) / f"{p.name}-{key}.json"
    if cache is not None and cache.is_file():
        try:
            return float(json.loads(cache.read_text())["blur_index"])
        except (ValueError, KeyError):
            pass  # a damaged cache entry is recomputed
    if seq.height < 16 or seq.width < 16:
        return float("nan")
    index = blur_index_frames(seq.frame(i)[0] for i in range(0, n, stride))
    value = mean_blur_extent(index)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(cache, json.dumps({"sequence": str(p), "frames": n, "stride": stride, "blur_index": value}) + "\n")
    return value
