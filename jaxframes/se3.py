"""SE(3): rigid frames (..., 4, 4) and twists `(v, omega)` (..., 6), translation first."""

from ._se3 import adjoint as adjoint
from ._se3 import exp as exp
from ._se3 import hat as hat
from ._se3 import interpolate as interpolate
from ._se3 import left_jacobian as left_jacobian
from ._se3 import left_jacobian_inverse as left_jacobian_inverse
from ._se3 import local as local
from ._se3 import log as log
from ._se3 import retract as retract
from ._se3 import right_jacobian as right_jacobian
from ._se3 import right_jacobian_inverse as right_jacobian_inverse
from ._se3 import vee as vee

__all__ = [
    "adjoint",
    "exp",
    "hat",
    "interpolate",
    "left_jacobian",
    "left_jacobian_inverse",
    "local",
    "log",
    "retract",
    "right_jacobian",
    "right_jacobian_inverse",
    "vee",
]
