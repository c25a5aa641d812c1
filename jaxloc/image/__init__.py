"""Image operations in JAX: sampling, resizing, filtering, Haar wavelets, the blur index,
and rain / fog / flare / night corruption for stereo pairs.

Conventions: images are ``(..., H, W)`` (``channels_last=True``: ``(..., H, W, C)``),
pixel coordinates ``(u, v)`` with integers at pixel centres, grayscale intensities in
[0, 1] for the weather models and the blur index.
"""

from jaxloc.image._blur_index import (
    BLUR_THRESHOLD as BLUR_THRESHOLD,
    BlurIndex as BlurIndex,
    blur_index as blur_index,
    blur_index_frames as blur_index_frames,
    edge_maxima as edge_maxima,
    mean_blur_extent as mean_blur_extent,
)
from jaxloc.image._color import rgb_to_gray as rgb_to_gray
from jaxloc.image._effects import (
    add_fog as add_fog,
    add_glare as add_glare,
    add_lens_flare as add_lens_flare,
    add_rain_streaks as add_rain_streaks,
    apply_night_exposure as apply_night_exposure,
    defocus as defocus,
)
from jaxloc.image._filter import (
    gaussian_blur as gaussian_blur,
    gaussian_kernel1d as gaussian_kernel1d,
    gaussian_radius as gaussian_radius,
    separable_filter as separable_filter,
)
from jaxloc.image._noise import add_sensor_noise as add_sensor_noise, hash_normal as hash_normal
from jaxloc.image._raindrops import (
    Raindrops as Raindrops,
    raindrop_layout as raindrop_layout,
    render_raindrops as render_raindrops,
)
from jaxloc.image._resize import avg_pool as avg_pool, pyramid as pyramid, resize as resize
from jaxloc.image._sample import bilinear_sample as bilinear_sample, warp_backward as warp_backward
from jaxloc.image._wavelet import haar_dwt2 as haar_dwt2, haar_idwt2 as haar_idwt2, haar_wavedec2 as haar_wavedec2
from jaxloc.image._weather import corrupt_image as corrupt_image, corrupt_stereo as corrupt_stereo
from jaxloc.image._weather_config import (
    WEATHER_PRESETS as WEATHER_PRESETS,
    WeatherConfig as WeatherConfig,
    weather_preset as weather_preset,
)
