"""Conversions to and from other libraries' and formats' pose conventions (explicit names:
direction and convention in each)."""

from ._convert import from_colmap_camera as from_colmap_camera
from ._convert import from_colmap_qvec_tvec as from_colmap_qvec_tvec
from ._convert import from_colmap_rigid3d_covariance as from_colmap_rigid3d_covariance
from ._convert import from_gtsam_pose3_covariance as from_gtsam_pose3_covariance
from ._convert import from_jaxlie_wxyz_xyz as from_jaxlie_wxyz_xyz
from ._convert import from_nerf_transform_matrix as from_nerf_transform_matrix
from ._convert import from_opencv_rvec_tvec as from_opencv_rvec_tvec
from ._convert import from_pytorch3d_R_T as from_pytorch3d_R_T
from ._convert import from_scipy_rotation as from_scipy_rotation
from ._convert import to_colmap_camera as to_colmap_camera
from ._convert import to_colmap_qvec_tvec as to_colmap_qvec_tvec
from ._convert import to_colmap_rigid3d_covariance as to_colmap_rigid3d_covariance
from ._convert import to_gtsam_pose3_covariance as to_gtsam_pose3_covariance
from ._convert import to_jaxlie_wxyz_xyz as to_jaxlie_wxyz_xyz
from ._convert import to_nerf_transform_matrix as to_nerf_transform_matrix
from ._convert import to_opencv_rvec_tvec as to_opencv_rvec_tvec
from ._convert import to_pytorch3d_R_T as to_pytorch3d_R_T
from ._convert import to_scipy_rotation as to_scipy_rotation

__all__ = [
    "from_colmap_camera",
    "from_colmap_qvec_tvec",
    "from_colmap_rigid3d_covariance",
    "from_gtsam_pose3_covariance",
    "from_jaxlie_wxyz_xyz",
    "from_nerf_transform_matrix",
    "from_opencv_rvec_tvec",
    "from_pytorch3d_R_T",
    "from_scipy_rotation",
    "to_colmap_camera",
    "to_colmap_qvec_tvec",
    "to_colmap_rigid3d_covariance",
    "to_gtsam_pose3_covariance",
    "to_jaxlie_wxyz_xyz",
    "to_nerf_transform_matrix",
    "to_opencv_rvec_tvec",
    "to_pytorch3d_R_T",
    "to_scipy_rotation",
]
