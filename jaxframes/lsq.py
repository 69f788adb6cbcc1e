"""Sparse nonlinear least squares on SE(3), SO(3) and Euclidean variables: pose graphs, bundle
adjustment (`colmap_problem` for a COLMAP model) and user-written factors, solved by
Levenberg-Marquardt or Powell's dogleg (see `solve`)."""

from ._bundle import ColmapProblem as ColmapProblem
from ._bundle import colmap_problem as colmap_problem
from ._lsq import FAST_COMPILE_OPTIONS as FAST_COMPILE_OPTIONS
from ._lsq import KINDS as KINDS
from ._lsq import LINEAR_SOLVERS as LINEAR_SOLVERS
from ._lsq import METHODS as METHODS
from ._lsq import Factor as Factor
from ._lsq import Result as Result
from ._lsq import bal_reprojection as bal_reprojection
from ._lsq import between as between
from ._lsq import chain_odometry as chain_odometry
from ._lsq import factor as factor
from ._lsq import prior as prior
from ._lsq import reprojection as reprojection
from ._lsq import solve as solve

__all__ = [
    "FAST_COMPILE_OPTIONS",
    "Factor",
    "KINDS",
    "LINEAR_SOLVERS",
    "METHODS",
    "ColmapProblem",
    "Result",
    "bal_reprojection",
    "between",
    "chain_odometry",
    "colmap_problem",
    "factor",
    "prior",
    "reprojection",
    "solve",
]
