"""SO(3): rotation matrices (..., 3, 3) and their conversions and calculus.

Rotation vectors are `exp` / `log` (also named `from_rotvec` / `to_rotvec`); quaternions are
wxyz unless the name says xyzw; Euler angles follow `scipy.spatial.transform.Rotation`.
"""

from . import _averaging, _euler, _quaternion, _so3
from ._jit import public

from_euler = public(_euler.from_euler, static_argnames=("seq",))
to_euler = public(_euler.to_euler, static_argnames=("seq",))
to_quaternion = public(_quaternion.from_matrix)
to_quaternion_xyzw = public(_quaternion.from_matrix_xyzw)
from_quaternion = public(_quaternion.to_matrix)
from_quaternion_xyzw = public(_quaternion.to_matrix_xyzw)
angle_between = public(_so3.angle_between)
exp = public(_so3.exp)
from_rotvec = exp
from_6d = public(_so3.from_6d)
hat = public(_so3.hat)
left_jacobian = public(_so3.left_jacobian)
left_jacobian_inverse = public(_so3.left_jacobian_inverse)
local = public(_so3.local)
log = public(_so3.log)
mean = public(_averaging.mean, static_argnames=("method", "iterations"))
median = public(_averaging.median, static_argnames=("iterations",))
to_rotvec = log
project = public(_so3.project)
retract = public(_so3.retract)
right_jacobian = public(_so3.right_jacobian)
right_jacobian_inverse = public(_so3.right_jacobian_inverse)
sample_uniform = _averaging.sample_uniform
slerp = public(_so3.slerp)
to_6d = public(_so3.to_6d)
vee = public(_so3.vee)

__all__ = [
    "angle_between",
    "exp",
    "from_6d",
    "from_euler",
    "from_quaternion",
    "from_quaternion_xyzw",
    "from_rotvec",
    "hat",
    "left_jacobian",
    "left_jacobian_inverse",
    "local",
    "log",
    "mean",
    "median",
    "project",
    "retract",
    "right_jacobian",
    "right_jacobian_inverse",
    "sample_uniform",
    "slerp",
    "to_6d",
    "to_euler",
    "to_quaternion",
    "to_quaternion_xyzw",
    "to_rotvec",
    "vee",
]
