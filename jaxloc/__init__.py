"""jaxloc: dense, differentiable stereo visual SLAM in JAX that stays localized in rain.

Subpackages (see the README's architecture section): ``geometry``, ``image``, ``data``,
``synth``, ``net``, ``ba``, ``slam``, ``grp``, ``heuristics``, ``metrics``, ``cli``.
"""

__version__ = "0.1.0"

from jaxloc.errors import JaxlocError as JaxlocError
