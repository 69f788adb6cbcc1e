"""jaxframes: homogeneous coordinate frames, SO(3) and SE(3) as pure, differentiable JAX functions.

Frames are (..., 4, 4) matrices `T_a_b` mapping frame-`b` coordinates to frame-`a` coordinates.
See `jaxframes.so3`, `jaxframes.se3` and `jaxframes.quaternion` for the rotation machinery.
"""

from . import _frames, _homogeneous
from . import camera as camera
from . import convert as convert
from . import io as io
from . import lsq as lsq
from . import optim as optim
from . import pose as pose
from . import quaternion as quaternion
from . import se2 as se2
from . import se3 as se3
from . import sim3 as sim3
from . import so2 as so2
from . import so3 as so3
from . import trajectory as trajectory
from . import uncertain as uncertain
from ._checking import checked as checked
from ._graph import FrameGraph as FrameGraph
from ._jit import public

apply = public(_frames.apply)
apply_direction = public(_frames.apply_direction)
compose = public(_frames.compose)
frame = public(_frames.frame)
from_rotation_translation = public(_frames.from_rotation_translation)
identity = public(_frames.identity, static_argnames=("shape", "dtype"))
invert = public(_frames.invert)
invert_rigid = public(_frames.invert_rigid)
is_rigid = public(_frames.is_rigid, static_argnames=("atol",))
orthonormalize = public(_frames.orthonormalize)
relative = public(_frames.relative)
rotation = public(_frames.rotation)
to_local = public(_frames.to_local)
translation = public(_frames.translation)
from_homogeneous = public(_homogeneous.from_homogeneous)
to_homogeneous = public(_homogeneous.to_homogeneous)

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
    "lsq",
    "invert_rigid",
    "is_rigid",
    "optim",
    "orthonormalize",
    "pose",
    "quaternion",
    "relative",
    "rotation",
    "se2",
    "se3",
    "sim3",
    "so2",
    "so3",
    "to_homogeneous",
    "to_local",
    "trajectory",
    "translation",
    "uncertain",
]
