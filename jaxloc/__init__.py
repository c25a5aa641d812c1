"""jaxloc: dense, differentiable stereo visual SLAM in JAX that stays localized in rain.

Subpackages (docs/design.md): ``geometry``, ``image``, ``data``, ``classical``, ``synth``,
``net``, ``ba``, ``slam``, ``grp``, ``heuristics``, ``metrics``, ``baselines``,
``evaluate``, ``osm``, ``viz``, ``cli``.
"""

__version__ = "0.1.0"

from jaxloc.errors import JaxlocError as JaxlocError
from jaxloc.compile_cache import enable_compile_cache as enable_compile_cache
