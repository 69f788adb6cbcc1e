"""Uncertain poses `(T, Sigma)`: `compose`, `invert`, `relative`, `fuse`, `mahalanobis`,
`sample`.

A covariance belongs to the right perturbation of its pose, `T_true = T @ se3.exp(eps)`,
`eps ~ N(0, Sigma)`, `Sigma` (..., 6, 6) in `(v, omega)` order (translation first). COLMAP's
and GTSAM's conventions are reached by `convert.to_/from_colmap_rigid3d_covariance` and
`convert.to_/from_gtsam_pose3_covariance`.
"""

from . import _uncertain
from ._jit import public

compose = public(_uncertain.compose, static_argnames=("order",))
fuse = public(_uncertain.fuse, static_argnames=("iterations",))
invert = public(_uncertain.invert)
mahalanobis = public(_uncertain.mahalanobis, static_argnames=("squared",))
relative = public(_uncertain.relative, static_argnames=("order",))
sample = public(_uncertain.sample, static_argnames=("shape",))

__all__ = ["compose", "fuse", "invert", "mahalanobis", "relative", "sample"]
