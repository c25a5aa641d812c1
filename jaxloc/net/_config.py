"""Shape-setting hyperparameters of the correspondence network."""

from __future__ import annotations

import dataclasses

__all__ = ["NetConfig", "DOWNSAMPLE"]

# The encoders work at 1/8 of the input resolution (DROID-SLAM / RAFT).
DOWNSAMPLE = 8


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Widths and sizes of :class:`jaxloc.net.CorrespondenceNet`.

    - `encoder_dims`: channels of the encoder's stages at 1/2, 1/4 and 1/8 resolution.
    - `feature_dim`: channels of the matching features (correlation is their dot product).
    - `hidden_dim`: channels of the ConvGRU state (`net`).
    - `context_dim`: channels of the context features fed to every GRU step (they enter
      as their share of the gates, computed once per frame: ``3·hidden_dim`` channels).
    - `corr_levels`, `corr_radius`: correlation pyramid depth and lookup radius
      (levels × (2r+1)² correlation features per pixel).
    - `motion_dim`: channels of the motion encoder output.
    - `head_dim`: channels of the hidden layer of the flow/confidence/damping heads.
    - `norm`: normalisation of the feature encoder ("instance" or "none"); the context
      encoder is never normalised (its absolute activations carry information).
    """

    encoder_dims: tuple[int, ...] = (24, 32, 48)
    feature_dim: int = 64
    hidden_dim: int = 48
    context_dim: int = 32
    corr_levels: int = 4
    corr_radius: int = 3
    motion_dim: int = 48
    head_dim: int = 48
    norm: str = "instance"

    def __post_init__(self):
        for name in ("feature_dim", "hidden_dim", "context_dim", "corr_levels", "motion_dim", "head_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.corr_radius < 0:
            raise ValueError(f"corr_radius must be >= 0, got {self.corr_radius}")
        if len(self.encoder_dims) != 3 or min(self.encoder_dims) < 1:
            raise ValueError(f"encoder_dims must be three positive widths, got {self.encoder_dims}")
        if self.norm not in ("instance", "none"):
            raise ValueError(f"norm must be 'instance' or 'none', got {self.norm!r}")

    @property
    def corr_channels(self) -> int:
        """Correlation features per pixel: levels × (2r+1)²."""
        return self.corr_levels * (2 * self.corr_radius + 1) ** 2
