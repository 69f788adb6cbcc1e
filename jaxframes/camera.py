"""Pinhole cameras, OpenCV conventions: x right, y down, z forward; `K` in pixels."""

from ._camera import distort as distort
from ._camera import in_front as in_front
from ._camera import intrinsics as intrinsics
from ._camera import look_at as look_at
from ._camera import opencv_to_opengl as opencv_to_opengl
from ._camera import opengl_to_opencv as opengl_to_opencv
from ._camera import project as project
from ._camera import reprojection_residuals as reprojection_residuals
from ._camera import undistort as undistort
from ._camera import unproject as unproject

__all__ = [
    "distort",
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
