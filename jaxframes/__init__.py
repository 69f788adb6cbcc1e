"""jaxframes: homogeneous coordinate frames, SO(3) and SE(3) as pure, differentiable JAX functions.

Frames are (..., 4, 4) matrices `T_a_b` mapping frame-`b` coordinates to frame-`a` coordinates.
See `jaxframes.so3`, `jaxframes.se3` and `jaxframes.quaternion` for the rotation machinery.
"""

from . import camera as camera
from . import convert as convert
from . import io as io
from . import optim as optim
from . import pose as pose
from . import quaternion as quaternion
from . import se3 as se3
from . import so3 as so3
from . import trajectory as trajectory
from ._checking import checked as checked
from ._frames import apply as apply
from ._frames import apply_direction as apply_direction
from ._frames import compose as compose
from ._frames import frame as frame
from ._frames import from_rotation_translation as from_rotation_translation
from ._frames import identity as identity
from ._frames import invert as invert
from ._frames import invert_rigid as invert_rigid
from ._frames import is_rigid as is_rigid
from ._frames import orthonormalize as orthonormalize
from ._frames import relative as relative
from ._frames import rotation as rotation
from ._frames import to_local as to_local
from ._frames import translation as translation
from ._graph import FrameGraph as FrameGraph
from ._homogeneous import from_homogeneous as from_homogeneous
from ._homogeneous import to_homogeneous as to_homogeneous

__version__ = "0.1.0"

__all__ = [
    "FrameGraph",
    "apply",
    "apply_direction",
    "camera",
    "checked",
    "compose",
    "convert",
    "frame",
    "from_homogeneous",
    "from_rotation_translation",
    "identity",
    "invert",
    "io",
    "invert_rigid",
    "is_rigid",
    "optim",
    "orthonormalize",
    "pose",
    "quaternion",
    "relative",
    "rotation",
    "se3",
    "so3",
    "to_homogeneous",
    "to_local",
    "trajectory",
    "translation",
]
