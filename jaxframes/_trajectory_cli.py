"""The command line `python -m jaxframes.trajectory {ape,rpe,kitti} REF EST [options]`.

Reads two trajectory files (TUM, KITTI or EuRoC, detected from the file or given with
`--format`), associates them by timestamp (nearest, or `--interpolate`; KITTI by index),
optionally aligns the estimate, and prints evo's statistics of the absolute or relative pose
error, or the KITTI benchmark's drift per segment length. Everything is computed in float64
whatever `jax_enable_x64` says, so the numbers are evo's (and the devkit's, to its single
precision): association, Umeyama's alignment, APE and RPE on the host in NumPy (`_host`, the
twins of the `trajectory` functions); the KITTI drift, the yaw-only alignment and the
interpolation by the `trajectory` functions themselves inside a float64 scope
(`jax.enable_x64`), after which the process's JAX configuration is what it was.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

import jax
import numpy as np

from . import _host, _trajectory, io

_FORMATS = ("auto", "tum", "kitti", "euroc")
_RELATION_TITLES = {
    "trans_part": "translation part (m)",
    "rot_part": "rotation part (unit-less)",
    "full": "full transformation (unit-less)",
    "angle_rad": "rotation angle in radians (rad)",
    "angle_deg": "rotation angle in degrees (deg)",
    "point_distance": "point distance (m)",
}
_UNIT_NAMES = {"f": "frames", "m": "m", "d": "deg", "r": "rad"}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m jaxframes.trajectory",
        description=(
            "Absolute (ape) and relative (rpe) pose error of an estimated trajectory against a "
            "reference, with the definitions of evo (evo_ape / evo_rpe), and the KITTI odometry "
            "benchmark's drift (kitti, the devkit's evaluate_odometry)."
        ),
    )
    metrics = parser.add_subparsers(dest="metric", required=True, metavar="{ape,rpe,kitti}")
    ape = metrics.add_parser("ape", help="absolute pose error (global consistency)")
    rpe = metrics.add_parser("rpe", help="relative pose error (drift over delta)")
    kitti = metrics.add_parser(
        "kitti",
        help="KITTI benchmark drift: translational (%%) and rotational (deg/m) error of the "
        "segments of 100, ..., 800 m of the reference's path",
    )
    for sub in (ape, rpe, kitti):
        sub.add_argument("ref", help="reference trajectory file")
        sub.add_argument("est", help="estimated trajectory file")
        sub.add_argument(
            "--format",
            choices=_FORMATS,
            default="auto",
            help="file format: tum (t x y z qx qy qz qw), kitti (3x4 row-major, no "
            "timestamps: poses match by index), euroc (CSV, ns); auto: .csv is euroc, "
            "otherwise 8 numbers per line is tum and 12 is kitti",
        )
        sub.add_argument(
            "-a", "--align", action="store_true", help="SE(3) Umeyama alignment of the estimate"
        )
        sub.add_argument(
            "-s",
            "--scale",
            action="store_true",
            help="correct the scale (Sim(3) with --align; the scale alone without it)",
        )
        sub.add_argument(
            "--align-yaw",
            action="store_true",
            help="yaw-only (4-DoF) alignment instead of --align's: a rotation about the "
            "vertical axis and a translation (with -s also the scale), for visual-inertial "
            "estimates",
        )
        sub.add_argument(
            "--yaw-axis",
            type=float,
            nargs=3,
            metavar=("X", "Y", "Z"),
            help="the vertical axis of --align-yaw (default 0 0 1; KITTI's cameras: 0 1 0)",
        )
        sub.add_argument(
            "--n-to-align", type=int, default=None, help="align on the first N poses only"
        )
        sub.add_argument(
            "--max-diff",
            type=float,
            default=None,
            help="largest time difference for associating poses by nearest timestamp "
            "(seconds; default 0.01)",
        )
        sub.add_argument(
            "--interpolate",
            action="store_true",
            help="associate by interpolation: the estimate's poses at the reference's "
            "timestamps, along the SE(3) geodesic between the two bracketing poses",
        )
        sub.add_argument(
            "--max-gap",
            type=float,
            default=None,
            help="with --interpolate: drop a reference timestamp whose bracketing estimate "
            "poses are further apart than this (seconds; default 0.5)",
        )
        sub.add_argument(
            "--offset", type=float, default=0.0, help="time offset added to the estimate (s)"
        )
        sub.add_argument("--plot", metavar="PNG", help="write a plot of both trajectories")
    for sub in (ape, rpe):
        sub.add_argument(
            "-r",
            "--relation",
            choices=list(_RELATION_TITLES),
            default="trans_part",
            help="pose relation of the error (evo's --pose_relation; default trans_part)",
        )
    rpe.add_argument(
        "-d", "--delta", type=float, default=1, help="distance of the pose pairs (default 1)"
    )
    rpe.add_argument(
        "-u",
        "--delta-unit",
        choices=list(_UNIT_NAMES),
        default="f",
        help="unit of delta: f frames, m metres of path, d degrees, r radians (default f)",
    )
    rpe.add_argument(
        "--all-pairs", action="store_true", help="use all pairs instead of consecutive pairs"
    )
    kitti.add_argument(
        "--lengths",
        type=float,
        nargs="+",
        default=list(_trajectory.KITTI_LENGTHS),
        metavar="M",
        help="segment lengths in metres (default 100 200 ... 800, the benchmark's)",
    )
    kitti.add_argument(
        "--step",
        type=int,
        default=10,
        help="frames between the segments' first frames (default 10, the benchmark's)",
    )
    return parser


def _detect_format(path: str) -> str:
    if path.lower().endswith(".csv"):
        return "euroc"
    with open(path, encoding="utf-8") as f:
        for line in f:
            text = line.strip()
            if text and not text.startswith("#"):
                width = len(text.split())
                if width in (8, 12):
                    return "tum" if width == 8 else "kitti"
                raise ValueError(
                    f"{path}: cannot tell the format from a line of {width} numbers (TUM has "
                    "8, KITTI 12); give --format"
                )
    raise ValueError(f"{path}: no data lines")


def _read(path: str, file_format: str) -> tuple[np.ndarray | None, np.ndarray]:
    """`(timestamps in seconds or None, (N, 4, 4) poses)`."""
    file_format = _detect_format(path) if file_format == "auto" else file_format
    if file_format == "tum":
        return io.read_tum(path)
    if file_format == "euroc":
        t_ns, T = io.read_euroc(path)
        return t_ns / 1e9, T
    return None, io.read_kitti(path)


def _float64():
    """A scope in which JAX computes in float64, whatever `jax_enable_x64` says outside it
    (`jax.enable_x64`, `jax.experimental.enable_x64` before JAX 0.8)."""
    scope = getattr(jax, "enable_x64", None)
    if scope is None:
        scope = importlib.import_module("jax.experimental").enable_x64
    return scope(True)


def _check_options(args) -> None:
    """Options that mean nothing without another one are a mistake, not silently ignored."""
    if args.max_gap is not None and not args.interpolate:
        raise ValueError("--max-gap goes with --interpolate")
    if args.max_diff is not None and args.interpolate:
        raise ValueError(
            "--max-diff limits the nearest-timestamp association; with --interpolate the "
            "limit is --max-gap"
        )
    if args.yaw_axis is not None and not args.align_yaw:
        raise ValueError("--yaw-axis goes with --align-yaw")


def _pair_up(args, t_ref, T_ref, t_est, T_est):
    if t_ref is None or t_est is None:
        if args.interpolate:
            raise ValueError("--interpolate needs timestamps; KITTI files have none")
        if len(T_ref) != len(T_est):
            raise ValueError(
                f"without timestamps the trajectories must be as long: {len(T_ref)} and "
                f"{len(T_est)} poses"
            )
        return T_ref, T_est, np.arange(len(T_ref)), "by index"
    if args.interpolate:
        max_gap = 0.5 if args.max_gap is None else args.max_gap
        with _float64():
            i_ref, T_at = _trajectory.associate_interpolated(
                t_ref, t_est, T_est, max_gap=max_gap, offset=args.offset
            )
        note = (
            f"{len(i_ref)} of {len(t_ref)} reference poses, the estimate interpolated at "
            f"their timestamps (max. gap {max_gap:g} s)"
        )
        return T_ref[i_ref], np.asarray(T_at, dtype=np.float64), t_ref[i_ref], note
    max_difference = 0.01 if args.max_diff is None else args.max_diff
    i_ref, i_est = _trajectory.associate(
        t_ref, t_est, max_difference=max_difference, offset=args.offset
    )
    note = f"{len(i_ref)} of {min(len(t_ref), len(t_est))} poses associated"
    return T_ref[i_ref], T_est[i_est], t_ref[i_ref], note


def _alignment_title(args) -> str:
    if args.align_yaw:
        if args.scale:
            return "(with yaw-only Umeyama alignment and scale, 5-DoF)"
        return "(with yaw-only Umeyama alignment, 4-DoF)"
    if args.align and args.scale:
        return "(with Sim(3) Umeyama alignment)"
    if args.align:
        return "(with SE(3) Umeyama alignment)"
    if args.scale:
        return "(scale corrected)"
    return "(not aligned)"


def main(argv: list[str] | None = None) -> int:
    """Runs `python -m jaxframes.trajectory` with the arguments `argv` (`sys.argv[1:]` if None).

    Prints the statistics to stdout, as evo's `evo_ape` / `evo_rpe` do, or the KITTI drift
    per segment length (`--help` lists the options), computed in float64.

    Returns:
      The exit status: 0, or 1 with a message on stderr for a missing or malformed file or an
      impossible request (e.g. no associated poses).
    """
    args = _parser().parse_args(argv)
    try:
        _check_options(args)
        t_ref, T_ref = _read(args.ref, args.format)
        t_est, T_est = _read(args.est, args.format)
        T_ref, T_est, times, note = _pair_up(args, t_ref, T_ref, t_est, T_est)
        if args.align or args.scale or args.align_yaw:
            T_est = _aligned(args, T_ref, T_est)
        if args.metric == "kitti":
            _kitti(args, T_ref, T_est, note)
            return 0
        if args.metric == "ape":
            errors = _host.absolute_pose_error(T_ref, T_est, args.relation)
            title = f"APE w.r.t. {_RELATION_TITLES[args.relation]}"
            at = times
        else:
            pairs = _trajectory.delta_pairs(
                T_est, args.delta, args.delta_unit, all_pairs=args.all_pairs
            )
            errors = _host.relative_pose_error(T_ref, T_est, pairs, args.relation)
            kind = "all pairs" if args.all_pairs else "consecutive pairs"
            title = (
                f"RPE w.r.t. {_RELATION_TITLES[args.relation]}\nfor delta = {args.delta:g} "
                f"({_UNIT_NAMES[args.delta_unit]}) using {kind}"
            )
            at = times[pairs[:, 1]]
        print(f"{title}\n{_alignment_title(args)}, {note}\n")
        stats = _host.statistics(errors)
        for name in sorted(stats):
            print(f"{name:>10}\t{stats[name]:.6f}")
        if args.plot:
            x_label = "time (s)" if np.asarray(at).dtype.kind == "f" else "pose"
            _plot(args.plot, T_ref, T_est, [(at, errors, x_label, title.splitlines()[0], "-")])
            print(f"\nplot: {args.plot}")
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


def _aligned(args, T_ref: np.ndarray, T_est: np.ndarray) -> np.ndarray:
    """The estimate aligned as `trajectory.align` and `apply_alignment` do, in float64."""
    count = len(T_ref) if args.n_to_align is None else args.n_to_align
    if not 1 <= count <= len(T_ref):
        raise ValueError(f"--n-to-align must be in [1, {len(T_ref)}], got {count}")
    if args.align_yaw:
        yaw_axis = None if args.yaw_axis is None else tuple(args.yaw_axis)
        with _float64():
            S, _ = _trajectory.align(
                T_ref, T_est, with_scale=args.scale, n=count, yaw_only=True, yaw_axis=yaw_axis
            )
        return _host.apply_alignment(np.asarray(S, dtype=np.float64), T_est)
    S, scale = _host.align_points(T_est[:count, :3, 3], T_ref[:count, :3, 3], with_scale=args.scale)
    if not args.align:  # --scale alone: the scale of the Sim(3) alignment, nothing else
        S = np.diag([scale, scale, scale, 1.0])
    return _host.apply_alignment(S, T_est)


# The devkit plots (and so reports) a length's mean error only over at least 3 segments.
_KITTI_MIN_SEGMENTS = 3


def _kitti(args, T_ref: np.ndarray, T_est: np.ndarray, note: str) -> None:
    """Prints (and plots) `trajectory.kitti_drift` of the two trajectories, in float64."""
    with _float64():
        drift = _trajectory.kitti_drift(T_ref, T_est, lengths=tuple(args.lengths), step=args.step)
        drift = jax.tree_util.tree_map(np.asarray, drift)
    count = drift.count_by_length
    if count.sum() == 0:
        path = float(np.sum(np.linalg.norm(np.diff(T_ref[:, :3, 3], axis=0), axis=-1)))
        raise ValueError(
            f"no segment of lengths {', '.join(f'{x:g}' for x in args.lengths)} m fits in the "
            f"reference's path of {path:.1f} m"
        )
    print(
        "KITTI odometry drift (the devkit's evaluate_odometry), segments of the reference's "
        f"path every {args.step} frames\n{_alignment_title(args)}, {note}\n"
    )
    print(f"{'length (m)':>12}{'segments':>10}{'translation (%)':>18}{'rotation (deg/m)':>18}")
    reported = count >= _KITTI_MIN_SEGMENTS
    for length, n, t, r, shown in zip(
        drift.lengths, count, drift.translation_by_length, drift.rotation_by_length, reported
    ):
        values = f"{t:>18.6f}{r:>18.6f}" if shown else f"{'-':>18}{'-':>18}"
        print(f"{length:>12g}{n:>10d}{values}")
    print(f"{'all':>12}{count.sum():>10d}{drift.translation:>18.6f}{drift.rotation:>18.6f}")
    if not reported.all():
        print(f"\n(-: fewer than {_KITTI_MIN_SEGMENTS} segments, not reported, as by the devkit)")
    if args.plot:
        curves = [
            (drift.lengths[reported], values[reported], "path length (m)", title, "s-")
            for values, title in [
                (drift.translation_by_length, "translation error (%)"),
                (drift.rotation_by_length, "rotation error (deg/m)"),
            ]
        ]
        _plot(args.plot, T_ref, T_est, curves, top_view=_widest_axes(T_ref))
        print(f"\nplot: {args.plot}")


def _widest_axes(T: np.ndarray) -> tuple[int, int]:
    """The two axes along which the positions extend most (x and z for KITTI's cameras)."""
    extent = np.ptp(T[:, :3, 3], axis=0)
    first, second = sorted(np.argsort(extent)[1:].tolist())
    return first, second


def _plot(path: str, T_ref, T_est, curves, top_view: tuple[int, int] = (0, 1)) -> None:
    """Writes the trajectories in the plane of the axes `top_view` beside one panel per curve
    `(x, y, x_label, title, line style)`."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ValueError(
            '--plot needs matplotlib (pip install -e ".[examples]" installs it)'
        ) from None
    fig, (paths, *panels) = plt.subplots(1, 1 + len(curves), figsize=(5.5 * (1 + len(curves)), 4.5))
    u, v = top_view
    paths.plot(T_ref[:, u, 3], T_ref[:, v, 3], "--", color="0.4", label="reference")
    paths.plot(T_est[:, u, 3], T_est[:, v, 3], color="tab:blue", label="estimate")
    paths.set_xlabel(f"{'xyz'[u]} (m)")
    paths.set_ylabel(f"{'xyz'[v]} (m)")
    paths.set_aspect("equal", adjustable="datalim")
    paths.legend()
    paths.set_title("trajectories (top view)")
    for panel, (x, y, x_label, title, style) in zip(panels, curves, strict=True):
        panel.plot(x, y, style, color="tab:red")
        panel.set_xlabel(x_label)
        panel.set_ylim(bottom=0)  # errors, as the devkit's plots
        panel.set_title(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
