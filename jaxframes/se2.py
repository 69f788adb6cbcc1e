"""SE(2): planar rigid frames (..., 3, 3) and tangents `(v_x, v_y, theta)` (..., 3),
translation first."""

from . import _planar
from ._jit import public

adjoint = public(_planar.se2_adjoint)
exp = public(_planar.se2_exp)
hat = public(_planar.se2_hat)
interpolate = public(_planar.se2_interpolate)
invert = public(_planar.se2_invert)
left_jacobian = public(_planar.se2_left_jacobian)
left_jacobian_inverse = public(_planar.se2_left_jacobian_inverse)
local = public(_planar.se2_local)
log = public(_planar.se2_log)
retract = public(_planar.se2_retract)
right_jacobian = public(_planar.se2_right_jacobian)
right_jacobian_inverse = public(_planar.se2_right_jacobian_inverse)
vee = public(_planar.se2_vee)

__all__ = [
    "adjoint",
    "exp",
    "hat",
    "interpolate",
    "invert",
    "left_jacobian",
    "left_jacobian_inverse",
    "local",
    "log",
    "retract",
    "right_jacobian",
    "right_jacobian_inverse",
    "vee",
]
