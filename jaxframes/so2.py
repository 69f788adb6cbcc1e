"""SO(2): planar rotations (..., 2, 2); tangent angles (..., 1)."""

from . import _planar
from ._jit import public

exp = public(_planar.so2_exp)
from_angle = public(_planar.so2_from_angle)
hat = public(_planar.so2_hat)
interpolate = public(_planar.so2_interpolate)
local = public(_planar.so2_local)
log = public(_planar.so2_log)
retract = public(_planar.so2_retract)
to_angle = public(_planar.so2_to_angle)
vee = public(_planar.so2_vee)

__all__ = ["exp", "from_angle", "hat", "interpolate", "local", "log", "retract", "to_angle", "vee"]
