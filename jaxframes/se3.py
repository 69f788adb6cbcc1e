"""SE(3): rigid frames (..., 4, 4) and twists `(v, omega)` (..., 6), translation first."""

from . import _averaging, _se3
from ._jit import public

adjoint = public(_se3.adjoint)
exp = public(_se3.exp)
hat = public(_se3.hat)
interpolate = public(_se3.interpolate)
left_jacobian = public(_se3.left_jacobian)
left_jacobian_inverse = public(_se3.left_jacobian_inverse)
local = public(_se3.local)
log = public(_se3.log)
mean = public(_averaging.mean_frames, static_argnames=("method", "iterations"))
retract = public(_se3.retract)
right_jacobian = public(_se3.right_jacobian)
right_jacobian_inverse = public(_se3.right_jacobian_inverse)
sample_uniform = _averaging.sample_uniform_frames
vee = public(_se3.vee)

__all__ = [
    "adjoint",
    "exp",
    "hat",
    "interpolate",
    "left_jacobian",
    "left_jacobian_inverse",
    "local",
    "log",
    "mean",
    "retract",
    "right_jacobian",
    "right_jacobian_inverse",
    "sample_uniform",
    "vee",
]
