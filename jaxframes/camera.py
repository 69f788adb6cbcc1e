"""Pinhole cameras, OpenCV conventions: x right, y down, z forward; `K` in pixels."""

from . import _camera
from ._camera import DISTORTION_MODELS as DISTORTION_MODELS
from ._jit import public

equirectangular_project = public(_camera.equirectangular_project)
equirectangular_unproject = public(_camera.equirectangular_unproject)
distort = public(_camera.distort, static_argnames=("distortion_model",))
in_front = public(_camera.in_front)
intrinsics = public(_camera.intrinsics)
look_at = public(_camera.look_at, static_argnames=("convention",))
opencv_to_opengl = public(_camera.opencv_to_opengl)
opengl_to_opencv = public(_camera.opengl_to_opencv)
project = public(_camera.project, static_argnames=("distortion_model",))
reprojection_residuals = public(
    _camera.reprojection_residuals, static_argnames=("distortion_model",)
)
undistort = public(_camera.undistort, static_argnames=("iterations", "distortion_model"))
unproject = public(_camera.unproject, static_argnames=("distortion_model",))

__all__ = [
    "DISTORTION_MODELS",
    "distort",
    "equirectangular_project",
    "equirectangular_unproject",
    "in_front",
    "intrinsics",
    "look_at",
    "opencv_to_opengl",
    "opengl_to_opencv",
    "project",
    "reprojection_residuals",
    "undistort",
    "unproject",
]
