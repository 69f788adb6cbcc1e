"""Camera pose estimation: `pnp` (closed form), `p3p` (minimal), `ransac` (outliers),
`refine` (Levenberg-Marquardt), `covariance` (of a refined pose), `align`."""

from . import _align, _p3p, _pnp
from ._jit import public
from ._pnp import PnPResult as PnPResult
from ._pose import RefineResult as RefineResult
from ._pose import Status as Status
from ._pose import refine as refine
from ._pose_covariance import covariance as covariance
from ._ransac import RansacResult as RansacResult
from ._ransac import ransac as ransac
from ._xla_cpu import CPU_COMPILER_OPTIONS as CPU_COMPILER_OPTIONS
from ._xla_cpu import FAST_COMPILE_OPTIONS as FAST_COMPILE_OPTIONS

# `refine`, `ransac` and `covariance` compile themselves; these three are plain functions whose
# direct calls `public` sends to one compiled program.
align = public(_align.align, static_argnames=("with_scale",))
p3p = public(_p3p.p3p)
pnp = public(_pnp.pnp, static_argnames=("distortion_model",))

__all__ = [
    "CPU_COMPILER_OPTIONS",
    "FAST_COMPILE_OPTIONS",
    "PnPResult",
    "RansacResult",
    "RefineResult",
    "Status",
    "align",
    "covariance",
    "p3p",
    "ransac",
    "pnp",
    "refine",
]
