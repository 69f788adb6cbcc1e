"""Camera pose estimation: `pnp` (closed form), `p3p` (minimal), `ransac` (outliers),
`refine` (Levenberg-Marquardt), `covariance` (of a refined pose), `align`."""

from ._align import align as align
from ._p3p import p3p as p3p
from ._pnp import PnPResult as PnPResult
from ._pnp import pnp as pnp
from ._pose import RefineResult as RefineResult
from ._pose import Status as Status
from ._pose import refine as refine
from ._pose_covariance import covariance as covariance
from ._ransac import RansacResult as RansacResult
from ._ransac import ransac as ransac
from ._xla_cpu import CPU_COMPILER_OPTIONS as CPU_COMPILER_OPTIONS
from ._xla_cpu import FAST_COMPILE_OPTIONS as FAST_COMPILE_OPTIONS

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
