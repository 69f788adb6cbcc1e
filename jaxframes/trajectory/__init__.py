"""Trajectory evaluation as evo and the KITTI benchmark define it: association (nearest
timestamp or interpolation), alignment (SE(3), Sim(3), yaw-only), APE, RPE, KITTI drift.

`python -m jaxframes.trajectory ape REF EST [--align] [--scale] [--plot out.png]` (and `rpe`,
`kitti`) evaluates trajectory files from the command line, in float64 as evo does; `--help`
lists the options. `main(argv)` runs it from Python.
"""

from .._trajectory import KittiDrift as KittiDrift
from .._trajectory import absolute_pose_error as absolute_pose_error
from .._trajectory import align as align
from .._trajectory import apply_alignment as apply_alignment
from .._trajectory import associate as associate
from .._trajectory import associate_interpolated as associate_interpolated
from .._trajectory import delta_pairs as delta_pairs
from .._trajectory import kitti_drift as kitti_drift
from .._trajectory import relative_pose_error as relative_pose_error
from .._trajectory import statistics as statistics
from .._trajectory_cli import main as main

__all__ = [
    "KittiDrift",
    "absolute_pose_error",
    "align",
    "apply_alignment",
    "associate",
    "associate_interpolated",
    "delta_pairs",
    "kitti_drift",
    "main",
    "relative_pose_error",
    "statistics",
]
