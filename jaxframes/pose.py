"""Camera pose estimation: `pnp` (closed form), `refine` (Levenberg-Marquardt), `align`."""

from ._align import align as align
from ._pnp import PnPResult as PnPResult
from ._pnp import PnPStatus as PnPStatus
from ._pnp import pnp as pnp
from ._pose import RefineResult as RefineResult
from ._pose import Status as Status
from ._pose import refine as refine

__all__ = ["PnPResult", "PnPStatus", "RefineResult", "Status", "align", "pnp", "refine"]
