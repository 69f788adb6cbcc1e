"""Unit quaternions (..., 4) in wxyz order (scalar first), Hamilton product."""

from ._quaternion import canonicalize as canonicalize
from ._quaternion import conjugate as conjugate
from ._quaternion import from_matrix as from_matrix
from ._quaternion import from_xyzw as from_xyzw
from ._quaternion import multiply as multiply
from ._quaternion import normalize as normalize
from ._quaternion import rotate as rotate
from ._quaternion import to_matrix as to_matrix
from ._quaternion import to_xyzw as to_xyzw

__all__ = [
    "canonicalize",
    "conjugate",
    "from_matrix",
    "from_xyzw",
    "multiply",
    "normalize",
    "rotate",
    "to_matrix",
    "to_xyzw",
]
