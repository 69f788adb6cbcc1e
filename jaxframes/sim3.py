"""Sim(3): similarities (..., 4, 4) `[[s R, t], [0, 1]]` and tangents `(v, omega, log s)`
(..., 7), translation first. Compose, apply and invert them with `jaxframes.compose`,
`jaxframes.apply` and `sim3.invert`; `pose.align` and `trajectory.align` with `with_scale=True`
return them."""

from . import _sim3
from ._jit import public

adjoint = public(_sim3.adjoint)
exp = public(_sim3.exp)
from_scale_rotation_translation = public(_sim3.from_scale_rotation_translation)
hat = public(_sim3.hat)
interpolate = public(_sim3.interpolate)
invert = public(_sim3.invert)
left_jacobian = public(_sim3.left_jacobian)
local = public(_sim3.local)
log = public(_sim3.log)
retract = public(_sim3.retract)
right_jacobian = public(_sim3.right_jacobian)
rotation = public(_sim3.rotation)
scale = public(_sim3.scale)
vee = public(_sim3.vee)

__all__ = [
    "adjoint",
    "exp",
    "from_scale_rotation_translation",
    "hat",
    "interpolate",
    "invert",
    "left_jacobian",
    "local",
    "log",
    "retract",
    "right_jacobian",
    "rotation",
    "scale",
    "vee",
]
