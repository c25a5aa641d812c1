"""The dense correspondence network (DROID-SLAM's design, in equinox) and its training.

Typical VO use::

    model, meta = jaxloc.net.load_default()
    fmap, net, ctx = jaxloc.net.encode(model, frames)            # (B, H, W) in [0, 1]
    pyr = model.corr_pyramid(fmap[ii], fmap[jj])                 # edges i -> j
    it = jaxloc.net.run_updates(model, pyr, net[ii], ctx[ii], coords1, n_iters=4, ii=ii)
    # or one iteration at a time, with BA in between: model.update_step(...)
"""

from jaxloc.net._config import DOWNSAMPLE as DOWNSAMPLE, NetConfig as NetConfig
from jaxloc.net._corr import CorrPyramid as CorrPyramid, corr_lookup as corr_lookup, corr_pyramid as corr_pyramid
from jaxloc.net._losses import Batch as Batch, block_labels as block_labels, flow_losses as flow_losses
from jaxloc.net._model import (
    CorrespondenceNet as CorrespondenceNet,
    Iterates as Iterates,
    UpdateOutput as UpdateOutput,
    check_image_size as check_image_size,
    coords_grid as coords_grid,
    encode as encode,
    motion_filter_flow as motion_filter_flow,
    predict_flow as predict_flow,
    run_updates as run_updates,
    upsample_flow as upsample_flow,
)
from jaxloc.net._pairs import FlowPair as FlowPair, KINDS as KINDS, PRESETS as PRESETS, corrupt as corrupt, sample_pair as sample_pair
from jaxloc.net._train import (
    BALossConfig as BALossConfig,
    DataConfig as DataConfig,
    TrainConfig as TrainConfig,
    bank_windows as bank_windows,
    make_batch as make_batch,
    make_optimizer as make_optimizer,
    make_train_step as make_train_step,
    make_windows as make_windows,
    train as train,
    validation_pairs as validation_pairs,
    warm_start as warm_start,
)
from jaxloc.net._ba_loss import Windows as Windows, ba_losses as ba_losses
from jaxloc.net._widen import widen as widen, widening_error as widening_error
from jaxloc.net._weights import (
    DEFAULT_WEIGHTS as DEFAULT_WEIGHTS,
    default_weights_path as default_weights_path,
    load_default as load_default,
    load_weights as load_weights,
    metadata_path as metadata_path,
    save_weights as save_weights,
)
