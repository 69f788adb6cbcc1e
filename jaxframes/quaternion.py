"""Unit quaternions (..., 4) in wxyz order (scalar first), Hamilton product."""

from . import _quaternion, _so3
from ._jit import public

canonicalize = public(_quaternion.canonicalize)
conjugate = public(_quaternion.conjugate)
from_matrix = public(_quaternion.from_matrix)
from_rotvec = public(_so3.quaternion_from_rotvec)
from_xyzw = public(_quaternion.from_xyzw)
multiply = public(_quaternion.multiply)
normalize = public(_quaternion.normalize)
power = public(_so3.quaternion_power)
rotate = public(_quaternion.rotate)
slerp = public(_so3.quaternion_slerp)
to_matrix = public(_quaternion.to_matrix)
to_rotvec = public(_so3.rotvec_from_quaternion)
to_xyzw = public(_quaternion.to_xyzw)

__all__ = [
    "canonicalize",
    "conjugate",
    "from_matrix",
    "from_rotvec",
    "from_xyzw",
    "multiply",
    "normalize",
    "power",
    "rotate",
    "slerp",
    "to_matrix",
    "to_rotvec",
    "to_xyzw",
]
