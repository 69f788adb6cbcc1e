"""Trajectory evaluation as evo defines it: association, alignment, APE, RPE, statistics.

`python -m jaxframes.trajectory ape REF EST [--align] [--scale] [--plot out.png]` (and `rpe`)
evaluates trajectory files from the command line; `--help` lists the options.
"""

from .._trajectory import absolute_pose_error as absolute_pose_error
from .._trajectory import align as align
from .._trajectory import associate as associate
from .._trajectory import delta_pairs as delta_pairs
from .._trajectory import relative_pose_error as relative_pose_error
from .._trajectory import statistics as statistics

__all__ = [
    "absolute_pose_error",
    "align",
    "associate",
    "delta_pairs",
    "relative_pose_error",
    "statistics",
]
