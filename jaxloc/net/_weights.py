"""Weights files: ``<name>.eqx`` (equinox leaf serialisation) + ``<name>.json`` metadata.

The JSON holds the network config (so the skeleton can be rebuilt), the training
config, steps, seeds, metrics and the command that produced the weights. A missing,
corrupt or mismatched file is a :class:`JaxlocError` naming it.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
from typing import Any

import equinox as eqx
import jax

from jaxloc.config import config_from_dict, config_to_dict
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_bytes, atomic_write_text
from jaxloc.net._config import NetConfig
from jaxloc.net._model import CorrespondenceNet

__all__ = ["save_weights", "load_weights", "metadata_path", "default_weights_path", "load_default", "DEFAULT_WEIGHTS"]

DEFAULT_WEIGHTS = "real_ms"
_WEIGHTS_DIR = pathlib.Path(__file__).resolve().parent / "weights"


def metadata_path(path: str | os.PathLike) -> pathlib.Path:
    """The metadata JSON next to a weights file (``x.eqx`` -> ``x.json``)."""
    return pathlib.Path(path).with_suffix(".json")


def default_weights_path(name: str = DEFAULT_WEIGHTS) -> pathlib.Path:
    """Path of shipped weights ``jaxloc/net/weights/<name>.eqx``."""
    return _WEIGHTS_DIR / f"{name}.eqx"


def save_weights(path: str | os.PathLike, model: CorrespondenceNet, metadata: dict[str, Any] | None = None) -> None:
    """Write ``model``'s arrays to ``path`` and its config + `metadata` to the JSON beside it (atomically)."""
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, model)
    meta = dict(metadata or {})
    meta["net"] = config_to_dict(model.cfg)
    meta["format"] = "jaxloc.net/1"
    atomic_write_bytes(path, buf.getvalue())
    atomic_write_text(metadata_path(path), json.dumps(meta, indent=2, sort_keys=False) + "\n")


def skeleton(cfg: NetConfig) -> CorrespondenceNet:
    """A model of config `cfg` with shape-only leaves (to deserialise into)."""
    return eqx.filter_eval_shape(CorrespondenceNet, cfg, jax.random.PRNGKey(0))


def load_weights(path: str | os.PathLike) -> tuple[CorrespondenceNet, dict[str, Any]]:
    """Load ``(model, metadata)`` from a weights file and its JSON."""
    path = pathlib.Path(path)
    mpath = metadata_path(path)
    if not path.is_file():
        raise JaxlocError(path, "weights file not found")
    if not mpath.is_file():
        raise JaxlocError(mpath, "metadata JSON of the weights not found")
    try:
        meta = json.loads(mpath.read_text(encoding="utf-8"))
        if not isinstance(meta, dict) or not isinstance(meta.get("net"), dict):
            raise ValueError("no 'net' section")
    except (ValueError, UnicodeDecodeError) as e:
        raise JaxlocError(mpath, f"corrupt weights metadata: {e}") from None
    cfg = config_from_dict(NetConfig, meta["net"], str(mpath))
    try:
        with open(path, "rb") as f:
            model = eqx.tree_deserialise_leaves(f, skeleton(cfg))
        # A file with surplus bytes is not the model described by the metadata.
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
        buf = io.BytesIO()
        eqx.tree_serialise_leaves(buf, model)
        if len(buf.getvalue()) != size:
            raise ValueError(f"file has {size} bytes, the configured network {len(buf.getvalue())}")
    except JaxlocError:
        raise
    except Exception as e:  # equinox/numpy raise assorted errors on truncated or foreign data
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JaxlocError(path, f"corrupt or mismatched weights (network config from {mpath.name}): {msg}") from None
    return model, meta


def load_default(name: str = DEFAULT_WEIGHTS) -> tuple[CorrespondenceNet, dict[str, Any]]:
    """The shipped weights the VO uses by default."""
    return load_weights(default_weights_path(name))
