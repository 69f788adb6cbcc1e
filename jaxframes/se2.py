"""SE(2): planar rigid frames (..., 3, 3) and tangents `(v_x, v_y, theta)` (..., 3),
translation first."""

from . import _planar
from ._jit import public

adjoint = public(_planar.se2_adjoint)
exp = public(_planar.se2_exp)
hat = public(_planar.se2_hat)
interpolate = public(_planar.se2_interpolate)
invert = public(_planar.se2_invert)
local = public(_planar.se2_local)
log = public(_planar.se2_log)
retract = public(_planar.se2_retract)
vee = public(_planar.se2_vee)

__all__ = ["adjoint", "exp", "hat", "interpolate", "invert", "local", "log", "retract", "vee"]
