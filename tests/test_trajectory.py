"""Tests of `jaxframes.trajectory` against evo (the reference implementation of APE / RPE),
against a plain transcription of the KITTI devkit's evaluate_odometry.cpp (the KITTI drift),
and against known answers: a rigidly moved and scaled copy, a constant drift, a screw motion
sampled at two clocks, a known yaw and translation."""

from __future__ import annotations

import ast
import copy
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import assert_close
from scipy.linalg import expm, logm
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

import jaxframes as jf
from jaxframes import io
from jaxframes import trajectory as tr

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core import sync  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402

RELATIONS = ["trans_part", "rot_part", "full", "angle_rad", "angle_deg"]
EVO_RELATIONS = {
    "trans_part": evo_metrics.PoseRelation.translation_part,
    "rot_part": evo_metrics.PoseRelation.rotation_part,
    "full": evo_metrics.PoseRelation.full_transformation,
    "angle_rad": evo_metrics.PoseRelation.rotation_angle_rad,
    "angle_deg": evo_metrics.PoseRelation.rotation_angle_deg,
    "point_distance": evo_metrics.PoseRelation.point_distance,
}
# The JAX functions compute in their input's dtype: float32 under JAX's defaults.
IN_FLOAT64 = "compares the JAX metrics in float64 with evo at 1e-10"

EVO_UNITS = {
    "f": evo_metrics.Unit.frames,
    "m": evo_metrics.Unit.meters,
    "d": evo_metrics.Unit.degrees,
    "r": evo_metrics.Unit.radians,
}


def walk(rng, n, step=0.1, turn=0.05):
    """(n, 4, 4) poses of a smooth random walk: body-frame steps and turns."""
    T = np.eye(4)
    poses = []
    for _ in range(n):
        delta = np.eye(4)
        delta[:3, :3] = Rotation.from_rotvec(rng.normal(scale=turn, size=3)).as_matrix()
        delta[:3, 3] = [step, 0, 0] + rng.normal(scale=step / 5, size=3)
        T = T @ delta
        poses.append(T)
    return np.stack(poses)


def noisy(rng, T, sigma_t=0.05, sigma_r=0.02):
    out = T.copy()
    out[:, :3, :3] = (
        Rotation.from_rotvec(rng.normal(scale=sigma_r, size=(len(T), 3))).as_matrix() @ T[:, :3, :3]
    )
    out[:, :3, 3] += rng.normal(scale=sigma_t, size=(len(T), 3))
    return out


def evo_trajectory(T, t=None):
    t = np.arange(len(T), dtype=float) if t is None else t
    return PoseTrajectory3D(poses_se3=list(T), timestamps=t)


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(0)
    T_ref = walk(rng, 120)
    # The estimate: noisy, in another world frame, scaled by 1.3.
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()
    offset[:3, 3] = [5.0, -2.0, 1.0]
    T_est = noisy(rng, T_ref)
    T_est[:, :3, 3] *= 1.3
    return T_ref, offset @ T_est


def evo_aligned(T_ref, T_est, align, scale):
    traj_ref, traj_est = evo_trajectory(T_ref), evo_trajectory(T_est)
    if align or scale:
        traj_est.align(traj_ref, correct_scale=scale, correct_only_scale=scale and not align)
    return traj_ref, traj_est


def aligned(T_ref, T_est, **options):
    return tr.apply_alignment(tr.align(T_ref, T_est, **options)[0], T_est)


def assert_gradient_matches_differences(loss, n, rng, atol):
    """`jax.grad(loss)` at zero twists `(n, 6)` (one on every pose) against a central
    difference along a random direction."""
    xi = np.zeros((n, 6))
    g = np.asarray(jax.jit(jax.grad(loss))(xi))
    direction = rng.normal(size=xi.shape)
    h = 1e-6
    fd = (loss(xi + h * direction) - loss(xi - h * direction)) / (2 * h)
    assert_close(np.sum(g * direction), fd, atol=atol, rtol=1e-5)


@pytest.mark.float64(IN_FLOAT64)
@pytest.mark.parametrize("relation", RELATIONS)
@pytest.mark.parametrize(
    ("align", "scale"), [(False, False), (True, False), (True, True), (False, True)]
)
def test_ape_matches_evo(pair, relation, align, scale):
    T_ref, T_est = pair
    traj_ref, traj_est = evo_aligned(T_ref, T_est, align, scale)
    ape = evo_metrics.APE(EVO_RELATIONS[relation])
    ape.process_data((traj_ref, traj_est))
    if align or scale:
        T_est = aligned(T_ref, T_est, with_scale=scale, only_scale=scale and not align)
    errors = tr.absolute_pose_error(T_ref, T_est, relation=relation)
    assert_close(errors, ape.error, atol=1e-10, rtol=1e-10)
    ours = tr.statistics(errors)
    for name, value in ape.get_all_statistics().items():
        assert_close(ours[name], value, atol=1e-10, rtol=1e-10, err_msg=name)


@pytest.mark.parametrize("relation", [*RELATIONS, "point_distance"])
def test_float32_metrics_match_evo_to_float32_accuracy(pair, relation):
    # Float32 in, float32 out, in either float mode: evo's values to float32's accuracy.
    T_ref, T_est = pair
    traj_ref, traj_est = evo_aligned(T_ref, T_est, True, True)
    T_ref32, T_est32 = T_ref.astype(np.float32), T_est.astype(np.float32)
    T_aligned = aligned(T_ref32, T_est32, with_scale=True)
    assert T_aligned.dtype == np.float32
    assert_close(T_aligned, np.stack(traj_est.poses_se3), atol=2e-5)
    rpe = evo_metrics.RPE(EVO_RELATIONS[relation], 3, evo_metrics.Unit.frames)
    rpe.process_data((traj_ref, traj_est))
    errors = tr.relative_pose_error(T_ref32, T_aligned, delta=3, relation=relation)
    assert errors.dtype == np.float32
    assert_close(errors, rpe.error, atol=1e-5 if relation != "angle_deg" else 6e-4)
    if relation != "point_distance":
        ape = evo_metrics.APE(EVO_RELATIONS[relation])
        ape.process_data((traj_ref, traj_est))
        errors = tr.absolute_pose_error(T_ref32, T_aligned, relation=relation)
        assert errors.dtype == np.float32
        assert_close(errors, ape.error, atol=1e-5 if relation != "angle_deg" else 6e-4)


@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs"),
    [
        (1, "f", False),
        (7, "f", False),
        (5, "f", True),
        (2.0, "m", False),
        (1.5, "m", True),
        (20.0, "d", False),
        (0.2, "r", False),
        (12.0, "d", True),
    ],
)
@pytest.mark.float64(IN_FLOAT64)
@pytest.mark.parametrize("relation", [*RELATIONS, "point_distance"])
def test_rpe_matches_evo(pair, delta, unit, all_pairs, relation):
    T_ref, T_est = pair
    traj_ref, traj_est = evo_aligned(T_ref, T_est, True, True)
    rpe = evo_metrics.RPE(EVO_RELATIONS[relation], delta, EVO_UNITS[unit], all_pairs=all_pairs)
    rpe.process_data((traj_ref, traj_est))
    T_aligned = np.asarray(aligned(T_ref, T_est, with_scale=True))
    pairs = tr.delta_pairs(T_aligned, delta, unit, all_pairs=all_pairs)
    np.testing.assert_array_equal(pairs[:, 1], rpe.delta_ids)
    errors = tr.relative_pose_error(
        T_ref, T_aligned, delta=delta, delta_unit=unit, all_pairs=all_pairs, relation=relation
    )
    assert_close(errors, rpe.error, atol=1e-10, rtol=1e-9)


def test_association_matches_evo():
    rng = np.random.default_rng(3)
    t_ref = np.cumsum(rng.uniform(0.02, 0.04, 300))
    t_est = np.sort(rng.uniform(-0.5, t_ref[-1] + 0.5, 200))
    T_ref, T_est = walk(rng, 300), walk(rng, 200)
    for max_difference, offset in [(0.01, 0.0), (0.005, 0.1), (0.02, -0.05)]:
        i_ref, i_est = tr.associate(t_ref, t_est, max_difference=max_difference, offset=offset)
        a, b = sync.associate_trajectories(
            evo_trajectory(T_ref, t_ref),
            evo_trajectory(T_est, t_est),
            max_diff=max_difference,
            offset_2=offset,
        )
        np.testing.assert_array_equal(t_ref[i_ref], a.timestamps)
        np.testing.assert_array_equal(t_est[i_est], b.timestamps)
        assert np.all(np.abs(t_ref[i_ref] - t_est[i_est] - offset) <= max_difference)
    # The shorter trajectory leads; ties go to the earlier timestamp.
    i_ref, i_est = tr.associate([0.0, 1.0, 2.0], [0.5, 1.5], max_difference=0.5)
    assert i_ref.tolist() == [0, 1] and i_est.tolist() == [0, 1]
    with pytest.raises(ValueError, match="no timestamps match within max_difference=0.01"):
        tr.associate([0.0, 1.0], [5.0, 6.0])


@pytest.mark.parametrize(
    "dtype", [pytest.param(np.float64, marks=pytest.mark.float64("float64 arrays")), np.float32]
)
def test_a_rigidly_moved_and_scaled_copy_aligns_to_zero_error(pair, dtype):
    T_ref = pair[0]
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec([1.0, 2.0, -0.5]).as_matrix()
    S[:3, 3] = [100.0, -40.0, 3.0]
    T_est = S @ T_ref
    T_est[:, :3, 3] *= 0.25  # (the scale of a monocular estimate)
    T_est = T_est.astype(dtype)
    T_ref_est, scale = tr.align(T_ref.astype(dtype), T_est, with_scale=True)
    assert T_ref_est.dtype == scale.dtype == dtype and T_ref_est.shape == (4, 4)
    tol = 1e-11 if dtype == np.float64 else 2e-4
    assert_close(scale, 4.0, atol=0, rtol=tol)
    # The alignment undoes S and the scale: T_ref_est = [[4 R^T, -4 R^T t], [0, 1]].
    expected = np.linalg.inv(S)
    expected[:3, :3] *= 4
    assert_close(T_ref_est, expected, atol=300 * tol)
    # The same as pose.align of the positions: the same return, (T_dst_src, scale).
    T_points, scale_points = jf.pose.align(
        T_est[:, :3, 3], T_ref[:, :3, 3].astype(dtype), with_scale=True
    )
    assert_close(T_ref_est, T_points, atol=10 * tol)  # (one jitted program, one not)
    assert_close(scale, scale_points, atol=tol)
    moved = tr.apply_alignment(T_ref_est, T_est)
    assert moved.dtype == dtype
    for relation in RELATIONS:
        errors = tr.absolute_pose_error(T_ref.astype(dtype), moved, relation=relation)
        assert float(jnp.max(errors)) < (1e-9 if dtype == np.float64 else 5e-3), relation
    # Without scale the error is the scale's.
    T_rigid, one = tr.align(T_ref.astype(dtype), T_est)
    assert float(one) == 1.0
    rigid = tr.apply_alignment(T_rigid, T_est)
    assert_close(rigid, jf.compose(T_rigid, T_est), atol=10 * tol)  # rigid: a composition
    assert float(tr.statistics(tr.absolute_pose_error(T_ref, rigid))["rmse"]) > 0.1
    # Only the scale: [[s I, 0], [0, 1]], the positions scaled and the rotations kept.
    T_scale, s = tr.align(T_ref.astype(dtype), T_est, only_scale=True)
    assert_close(T_scale, np.diag([float(s)] * 3 + [1.0]), atol=0)
    scaled = tr.apply_alignment(T_scale, T_est)
    assert_close(scaled[:, :3, :3], T_est[:, :3, :3], atol=10 * tol)
    assert_close(scaled[:, :3, 3], float(s) * T_est[:, :3, 3], atol=0, rtol=10 * tol)


@pytest.mark.float64("compares the JAX metrics in float64 with the analytic drift at 1e-12")
def test_a_constant_drift_gives_the_analytic_rpe():
    rng = np.random.default_rng(5)
    T_ref = walk(rng, 60)
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.01]).as_matrix()
    D[:3, 3] = [0.02, -0.01, 0.005]
    # The estimate composes every reference step with the same error D.
    T_est = [T_ref[0]]
    for i in range(1, len(T_ref)):
        T_est.append(T_est[-1] @ np.linalg.inv(T_ref[i - 1]) @ T_ref[i] @ D)
    T_est = np.stack(T_est)
    trans = tr.relative_pose_error(T_ref, T_est)
    angle = tr.relative_pose_error(T_ref, T_est, relation="angle_rad")
    assert_close(trans, np.full(len(T_ref) - 1, np.linalg.norm(D[:3, 3])), atol=1e-12)
    assert_close(angle, np.full(len(T_ref) - 1, 0.01), atol=1e-12)
    # Pure translations with a drift d per step: over k frames the error is k |d|.
    T_ref = np.broadcast_to(np.eye(4), (40, 4, 4)).copy()
    T_ref[:, :3, 3] = np.cumsum(rng.normal(size=(40, 3)), axis=0)
    T_est = T_ref.copy()
    d = np.array([0.01, 0.02, -0.02])
    T_est[:, :3, 3] += np.arange(40)[:, None] * d
    for k in (1, 3, 13):
        errors = tr.relative_pose_error(T_ref, T_est, delta=k, all_pairs=True)
        assert_close(errors, np.full(40 - k, k * np.linalg.norm(d)), atol=1e-12)


@pytest.mark.float64("compares batched and jitted float64 results at 1e-13 and gradients")
def test_batched_jitted_and_differentiable(pair):
    T_ref, T_est = pair
    rng = np.random.default_rng(7)
    batch = np.stack([T_est, noisy(rng, T_est), noisy(rng, T_est)])

    @jax.jit
    def rmse(T_ref, T_est):
        T_aligned = aligned(T_ref, T_est, with_scale=True)
        ape = tr.absolute_pose_error(T_ref, T_aligned)
        rpe = tr.relative_pose_error(T_ref, T_aligned, delta=2, relation="angle_deg")
        return tr.statistics(ape)["rmse"], tr.statistics(rpe)["rmse"]

    ape_batch, rpe_batch = rmse(T_ref, batch)
    assert ape_batch.shape == rpe_batch.shape == (3,)
    for b in range(3):
        ape_one, rpe_one = rmse(T_ref, batch[b])
        assert_close(ape_batch[b], ape_one, atol=1e-13)
        assert_close(rpe_batch[b], rpe_one, atol=1e-11)

    # Gradient with respect to a twist on every estimated pose, against central differences.
    @jax.jit
    def loss(xi):
        ape, rpe = rmse(T_ref, jf.se3.retract(T_est, xi))
        return ape + 0.1 * rpe

    assert_gradient_matches_differences(loss, len(T_est), rng, atol=1e-7)
    xi = np.zeros((len(T_est), 6))

    # At zero error every relation has a finite gradient.
    @jax.jit
    def zero_error_gradients(xi):
        def total(xi, relation):
            T = jf.se3.retract(T_ref, xi)
            return jnp.sum(tr.absolute_pose_error(T_ref, T, relation=relation))

        return [jax.grad(total)(xi, relation) for relation in RELATIONS]

    for relation, gradient in zip(RELATIONS, zero_error_gradients(xi)):
        assert np.all(np.isfinite(np.asarray(gradient))), relation


def test_errors_name_the_arguments(pair):
    T_ref, T_est = pair
    with pytest.raises(ValueError, match=r"same length N .* \(120, 4, 4\) and \(119, 4, 4\)"):
        tr.absolute_pose_error(T_ref, T_est[1:])
    with pytest.raises(ValueError, match="relation must be one of"):
        tr.absolute_pose_error(T_ref, T_est, relation="translation")
    with pytest.raises(ValueError, match="delta_unit must be one of f, m, d, r"):
        tr.delta_pairs(T_ref, 1, "s")
    with pytest.raises(ValueError, match="a delta in frames must be a positive integer"):
        tr.delta_pairs(T_ref, 1.5)
    with pytest.raises(ValueError, match="gives no pose pairs"):
        tr.delta_pairs(T_ref, 1e6, "m")
    with pytest.raises(ValueError, match="needs concrete poses"):
        jax.jit(lambda T: tr.relative_pose_error(T, T, delta=1.0, delta_unit="m"))(T_ref)
    with pytest.raises(ValueError, match=r"n must be in \[1, 120\]"):
        tr.align(T_ref, T_est, n=0)
    with pytest.raises(ValueError, match=r"T_est must be \(\.\.\., N, 4, 4\) poses"):
        tr.apply_alignment(np.eye(4), T_est[0])


def test_command_line_prints_evo_statistics_and_plots(tmp_path, pair, capsys):
    main = tr.main
    T_ref, T_est = pair
    t = 1e9 + 0.05 * np.arange(len(T_ref))
    io.write_tum(tmp_path / "ref.txt", t, T_ref)
    io.write_euroc(tmp_path / "est.csv", np.round(t * 1e9).astype(np.int64) + 1000, T_est)
    io.write_kitti(tmp_path / "est.kitti", T_est)
    pytest.importorskip("matplotlib")
    plot = tmp_path / "plot.png"
    assert (
        main(
            [
                "ape",
                str(tmp_path / "ref.txt"),
                str(tmp_path / "est.csv"),
                "-a",
                "-s",
                "--plot",
                str(plot),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    traj_ref, traj_est = evo_aligned(T_ref, T_est, True, True)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    assert "APE w.r.t. translation part (m)\n(with Sim(3) Umeyama alignment)" in out
    for name, value in ape.get_all_statistics().items():
        assert f"{name:>10}\t{value:.6f}" in out, name
    assert plot.stat().st_size > 10_000
    # RPE over KITTI files (matched by index) agrees with evo as well.
    io.write_kitti(tmp_path / "ref.kitti", T_ref)
    assert (
        main(
            [
                "rpe",
                str(tmp_path / "ref.kitti"),
                str(tmp_path / "est.kitti"),
                "-a",
                "-s",
                "-d",
                "2",
                "-u",
                "m",
                "-r",
                "angle_deg",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    rpe = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, 2.0, evo_metrics.Unit.meters)
    rpe.process_data(copy.deepcopy((traj_ref, traj_est)))
    assert "for delta = 2 (m) using consecutive pairs" in out
    assert f"      rmse\t{rpe.get_statistic(evo_metrics.StatisticsType.rmse):.6f}" in out
    # Errors go to stderr with exit status 1.
    assert main(["ape", str(tmp_path / "ref.txt"), str(tmp_path / "missing.txt")]) == 1
    assert "missing.txt" in capsys.readouterr().err


def run_program(args, home):
    """stdout of a fresh interpreter with JAX's defaults (float64 off) running `args`."""
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64", "JAXFRAMES_TEST_X64")}
    env["HOME"] = str(home)  # evo writes its settings file there
    done = subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def printed_statistics(text):
    """The statistics evo's and our command lines print, `{name: value}`."""
    lines = re.findall(r"^ *(max|mean|median|min|rmse|sse|std)\t(-?[0-9]+\.[0-9]{6})$", text, re.M)
    return {name: float(value) for name, value in lines}


@pytest.mark.parametrize(
    "options",
    [
        ["ape", "-a", "-s"],
        ["ape", "-s"],
        ["ape", "-r", "full"],
        ["rpe", "-a", "-d", "2", "-u", "m", "-r", "point_distance"],
    ],
)
def test_command_line_prints_what_evos_command_line_prints(tmp_path, pair, options):
    # Far from the origin, as UTM coordinates are (float32 resolves 0.5 m there), and with
    # timestamps since the epoch: the command line reads and computes in float64 on the host
    # whatever the flag says, so it prints evo's numbers digit for digit.
    if shutil.which("evo_ape") is None:
        pytest.skip("evo's command line (evo_ape) is not on PATH")
    T_ref, T_est = (T.copy() for T in pair)
    T_ref[:, :3, 3] += [5.4e5, 4.5e6, 120.0]
    T_est[:, :3, 3] += [5.4e5, 4.5e6, 120.0] if "-a" not in options else 0.0
    t = 1.7e9 + 0.05 * np.arange(len(T_ref))
    ref, est = tmp_path / "ref.txt", tmp_path / "est.txt"
    io.write_tum(ref, t, T_ref)
    io.write_tum(est, t + 0.001, T_est)
    metric, flags = options[0], options[1:]
    theirs = subprocess.run(
        [shutil.which(f"evo_{metric}"), "tum", str(ref), str(est), *flags],
        capture_output=True,
        text=True,
        env={**os.environ, "HOME": str(tmp_path), "MPLBACKEND": "Agg"},
        timeout=300,
        check=True,
    ).stdout
    ours = run_program(["-m", "jaxframes.trajectory", metric, str(ref), str(est), *flags], tmp_path)
    ours, theirs = printed_statistics(ours), printed_statistics(theirs)
    assert len(theirs) == 7 and ours.keys() == theirs.keys()
    for name, value in theirs.items():
        # The printed digits (6 decimals), up to one unit of the last where a float64 result
        # is a rounding away from a half (the unaligned errors of poses 4.5e6 m from the
        # origin cancel 13 digits).
        assert abs(ours[name] - value) <= 1.001e-6, (name, ours[name], value)


def test_command_line_leaves_the_jax_configuration_alone(tmp_path, pair):
    T_ref, T_est = pair
    io.write_kitti(tmp_path / "ref.kitti", T_ref)
    io.write_kitti(tmp_path / "est.kitti", T_est)
    before = jax.config.jax_enable_x64
    assert tr.main(["ape", str(tmp_path / "ref.kitti"), str(tmp_path / "est.kitti"), "-a"]) == 0
    assert jax.config.jax_enable_x64 == before
    # No module of the package calls `jax.config.update` (a program may; a library not).
    package = Path(jf.__file__).parent
    for path in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                target = node.func
                is_update = target.attr == "update" and isinstance(target.value, ast.Attribute)
                assert not (is_update and target.value.attr == "config"), (path, node.lineno)


def test_module_runs_as_a_program():
    done = subprocess.run(
        [sys.executable, "-m", "jaxframes.trajectory", "rpe", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--delta-unit" in done.stdout and not done.stderr


# --- KITTI drift: the devkit's definition, transcribed ---------------------------------------

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


def devkit_sequence_errors(poses_gt, poses_result, lengths=KITTI_LENGTHS, step_size=10):
    """`calcSequenceErrors` of the KITTI devkit's evaluate_odometry.cpp, loop for loop, in
    float64 (the devkit's `float`s aside): `(first, last, r_err / len, t_err / len, len)`."""

    def trajectory_distances(poses):
        dist = [0.0]
        for i in range(1, len(poses)):
            dx, dy, dz = poses[i - 1][:3, 3] - poses[i][:3, 3]
            dist.append(dist[i - 1] + math.sqrt(dx * dx + dy * dy + dz * dz))
        return dist

    def last_frame_from_segment_length(dist, first_frame, length):
        for i in range(first_frame, len(dist)):
            if dist[i] > dist[first_frame] + length:
                return i
        return -1

    err = []
    dist = trajectory_distances(poses_gt)
    for first_frame in range(0, len(poses_gt), step_size):
        for length in lengths:
            last_frame = last_frame_from_segment_length(dist, first_frame, length)
            if last_frame == -1:
                continue
            pose_delta_gt = np.linalg.inv(poses_gt[first_frame]) @ poses_gt[last_frame]
            pose_delta_result = np.linalg.inv(poses_result[first_frame]) @ poses_result[last_frame]
            pose_error = np.linalg.inv(pose_delta_result) @ pose_delta_gt
            d = 0.5 * (pose_error[0, 0] + pose_error[1, 1] + pose_error[2, 2] - 1.0)
            r_err = math.acos(max(min(d, 1.0), -1.0))
            t_err = math.sqrt(sum(pose_error[k, 3] ** 2 for k in range(3)))
            err.append((first_frame, last_frame, r_err / length, t_err / length, length))
    return err


def devkit_summary(err, lengths=KITTI_LENGTHS):
    """`saveErrorPlots` (per length: `fabs(len - length) < 1`, at least 3 values, else None)
    and `saveStats` (over all segments) in the leaderboard's units: (%, deg/m)."""
    by_length = []
    for length in lengths:
        chosen = [e for e in err if abs(e[4] - length) < 1.0]
        if len(chosen) > 2.5:
            t = sum(e[3] for e in chosen) / len(chosen)
            r = sum(e[2] for e in chosen) / len(chosen)
            by_length.append((100 * t, math.degrees(r), len(chosen)))
        else:
            by_length.append(None)
    t = sum(e[3] for e in err) / len(err)
    r = sum(e[2] for e in err) / len(err)
    return by_length, (100 * t, math.degrees(r))


def kitti_like(rng, n=4000):
    """(n, 4, 4) camera poses `T_world_cam` of a car at 10 Hz in KITTI's axes (x right, y down,
    z forward; the world is the first camera's frame): straight stretches and turns of about
    90 degrees at 6-14 m/s, with the small roll, pitch and height changes of a road."""
    dt = 0.1
    speed = 10 + 4 * np.sin(np.cumsum(rng.normal(0.0, 0.02, n)) + rng.uniform(0, 6))
    yaw_rate = np.zeros(n)
    k = 0
    while k < n:
        straight, turn = int(rng.integers(100, 400)), int(rng.integers(30, 80))
        yaw_rate[k + straight : k + straight + turn] = (
            rng.choice([-1, 1]) * math.pi / 2 / (turn * dt)
        )
        k += straight + turn
    T = np.eye(4)
    poses = [T]
    for i in range(1, n):
        step = np.eye(4)
        wobble = rng.normal(0.0, 2e-4, 3)  # pitch (about x) and roll (about z)
        step[:3, :3] = Rotation.from_rotvec([wobble[0], -yaw_rate[i] * dt, wobble[2]]).as_matrix()
        step[:3, 3] = [0.0, rng.normal(0.0, 0.005), speed[i] * dt]
        T = T @ step
        poses.append(T)
    return np.stack(poses)


def odometry(rng, T_ref, sigma_t=0.01, sigma_r=2e-4, bias=(0.0, 5e-5, 0.0)):
    """A visual-odometry-like estimate: the reference's steps, each with noise and a yaw bias."""
    out = [T_ref[0]]
    for i in range(1, len(T_ref)):
        noise = np.eye(4)
        noise[:3, :3] = Rotation.from_rotvec(rng.normal(0, sigma_r, 3) + bias).as_matrix()
        noise[:3, 3] = rng.normal(0, sigma_t, 3)
        out.append(out[-1] @ np.linalg.inv(T_ref[i - 1]) @ T_ref[i] @ noise)
    return np.stack(out)


@pytest.fixture(scope="module")
def drive():
    rng = np.random.default_rng(11)
    T_ref = kitti_like(rng)
    return T_ref, odometry(rng, T_ref)


def assert_matches_the_devkit(drift, err, lengths, n, step):
    """Every field of a `KittiDrift` against the transcription's segments, at 1e-10."""
    first = np.arange(0, n, step)
    np.testing.assert_array_equal(drift.first, first)
    last = np.full((len(first), len(lengths)), -1)
    translation = np.full(last.shape, np.nan)
    rotation = np.full(last.shape, np.nan)
    for first_frame, last_frame, r_err, t_err, length in err:
        f, k = first_frame // step, lengths.index(length)
        last[f, k] = last_frame
        translation[f, k], rotation[f, k] = 100 * t_err, math.degrees(r_err)
    np.testing.assert_array_equal(drift.last, last)
    assert_close(drift.segment_translation, translation, atol=1e-10, rtol=1e-10)
    assert_close(drift.segment_rotation, rotation, atol=1e-10, rtol=1e-10)
    count = np.sum(last >= 0, axis=0)
    np.testing.assert_array_equal(drift.count_by_length, count)
    by_length, (t_all, r_all) = devkit_summary(err, lengths)
    for k, reported in enumerate(by_length):
        if reported is not None:  # the devkit reports a length with at least 3 segments
            assert_close(drift.translation_by_length[k], reported[0], atol=1e-10, rtol=1e-10)
            assert_close(drift.rotation_by_length[k], reported[1], atol=1e-10, rtol=1e-10)
            assert reported[2] == count[k]
        elif count[k] == 0:
            assert np.isnan(drift.translation_by_length[k]) and np.isnan(
                drift.rotation_by_length[k]
            )
    assert_close(drift.translation, t_all, atol=1e-10, rtol=1e-10)
    assert_close(drift.rotation, r_all, atol=1e-10, rtol=1e-10)


@pytest.mark.float64("compares the KITTI drift in float64 with the devkit's definition at 1e-10")
def test_kitti_drift_matches_the_devkit_on_a_kitti_like_drive(drive):
    T_ref, T_est = drive
    path = np.sum(np.linalg.norm(np.diff(T_ref[:, :3, 3], axis=0), axis=-1))
    assert path > 3000  # several km, as KITTI's sequences
    err = devkit_sequence_errors(T_ref, T_est)
    drift = tr.kitti_drift(T_ref, T_est)
    assert drift.translation.shape == drift.rotation.shape == ()
    assert drift.segment_translation.shape == (400, 8) and drift.lengths.shape == (8,)
    assert_matches_the_devkit(drift, err, KITTI_LENGTHS, len(T_ref), 10)
    assert 0.3 < float(drift.translation) < 3 and 1e-3 < float(drift.rotation) < 1e-2  # as VO


@pytest.mark.float64("compares the KITTI drift in float64 with the devkit's definition at 1e-10")
@pytest.mark.parametrize(
    ("seed", "n", "lengths", "step"),
    [
        (0, 200, (1.0, 2.5, 5.0, 12.0), 10),
        (1, 57, (0.5, 3.0), 1),
        (2, 120, (2.0, 4.0, 8.0, 100.0), 7),  # 100 m: longer than the path, no segment
        (3, 2, (0.01,), 10),
    ],
)
def test_kitti_drift_matches_the_devkit_on_random_trajectories(seed, n, lengths, step):
    rng = np.random.default_rng(seed)
    T_ref = walk(rng, n)
    T_est = noisy(rng, T_ref)
    err = devkit_sequence_errors(T_ref, T_est, lengths, step)
    drift = tr.kitti_drift(T_ref, T_est, lengths=lengths, step=step)
    assert_matches_the_devkit(drift, err, lengths, n, step)


@pytest.mark.float64("compares the KITTI drift in float64 with evo's RPE at 1e-10")
def test_kitti_drift_equals_evos_rpe_where_their_segments_coincide():
    # evo's RPE in metres does not choose KITTI's segments: it pairs every pose (all_pairs) with
    # the pose whose path length from it is NEAREST to delta, or chains consecutive segments
    # that end where the path reaches delta (>=), and by default on the estimate's path;
    # KITTI starts a segment every 10th frame and ends it at the first pose strictly BEYOND
    # the length, on the reference's path, and divides by the nominal length. On a path of
    # 1 m steps the two coincide: KITTI's 99.5 m segments (i, i + 100) are evo's all-pairs
    # pairs for delta = 99.8 m on the reference (`pairs_from_reference`) at i = 0, 10, ...
    rng = np.random.default_rng(4)
    heading = np.cumsum(rng.normal(0, 0.05, 400))
    T_ref = np.tile(np.eye(4), (400, 1, 1))
    T_ref[:, :3, :3] = Rotation.from_euler("z", heading[:, None]).as_matrix()
    T_ref[1:, :3, 3] = np.cumsum(np.stack([np.cos(heading), np.sin(heading), 0 * heading], -1), 0)[
        :-1
    ]
    T_est = odometry(rng, T_ref, sigma_t=0.02, sigma_r=1e-3)
    drift = tr.kitti_drift(T_ref, T_est, lengths=(99.5,))
    first, last = np.asarray(drift.first), np.asarray(drift.last[:, 0])
    assert np.all(last[last >= 0] == first[last >= 0] + 100)
    traj_ref, traj_est = evo_trajectory(T_ref), evo_trajectory(T_est)
    for relation, ours, scale in [
        ("trans_part", drift.segment_translation[:, 0], 100 / 99.5),
        ("angle_deg", drift.segment_rotation[:, 0], 1 / 99.5),
    ]:
        rpe = evo_metrics.RPE(
            EVO_RELATIONS[relation],
            99.8,
            evo_metrics.Unit.meters,
            all_pairs=True,
            pairs_from_reference=True,
        )
        rpe.process_data((traj_ref, traj_est))
        theirs = dict(zip(np.asarray(rpe.delta_ids) - 100, rpe.error))
        kept = last >= 0
        assert kept.sum() == 30
        assert_close(ours[kept], [scale * theirs[i] for i in first[kept]], atol=1e-10, rtol=1e-10)


@pytest.mark.float64("compares the KITTI drift in float64 with known answers at 1e-12")
def test_kitti_drift_known_answers(drive):
    T_ref = drive[0][:1500]
    # The estimate in another world frame: no drift at all. The atan2 angle keeps the zero;
    # the devkit's acos(0.5 (tr - 1)) of a 1 rounded down is sqrt(2 eps) = 2e-8 rad or so.
    G = np.eye(4)
    G[:3, :3] = Rotation.from_rotvec([0.3, -1.0, 2.0]).as_matrix()
    G[:3, 3] = [100.0, -20.0, 5.0]
    drift = tr.kitti_drift(T_ref, G @ T_ref)
    assert float(jnp.nanmax(drift.segment_translation)) < 1e-12
    assert float(jnp.nanmax(drift.segment_rotation)) < 1e-12
    devkit = devkit_sequence_errors(T_ref, G @ T_ref)
    assert 1e-9 < max(e[2] * e[4] for e in devkit) < 1e-7
    # A straight line at 1 m per frame, the estimate 2% too long: a 10 m segment ends at the
    # first frame strictly beyond 10 m, 11 frames on, so its error is 2% of 11 m over 10 m.
    T_line = np.tile(np.eye(4), (60, 1, 1))
    T_line[:, 2, 3] = np.arange(60.0)
    T_long = T_line.copy()
    T_long[:, :3, 3] *= 1.02
    drift = tr.kitti_drift(T_line, T_long, lengths=(10.0, 50.0, 58.5, 59.0), step=5)
    np.testing.assert_array_equal(drift.count_by_length, [10, 2, 1, 0])
    np.testing.assert_array_equal(drift.last[:2, 0], [11, 16])
    assert_close(drift.translation_by_length[:3], [2.2, 2.04, 2 * 59 / 58.5], atol=1e-12)
    assert np.isnan(drift.translation_by_length[3])
    assert_close(drift.rotation_by_length[:3], 0.0, atol=0)
    assert_close(drift.translation, (10 * 2.2 + 2 * 2.04 + 2 * 59 / 58.5) / 13, atol=1e-12)


@pytest.mark.float64("compares batched, jitted and float64 KITTI drift at 1e-12 and gradients")
def test_kitti_drift_batched_jitted_and_differentiable(drive):
    T_ref, T_est = drive[0][:600], drive[1][:600]
    rng = np.random.default_rng(9)
    batch = np.stack([T_est, noisy(rng, T_est, 0.1, 0.002), odometry(rng, T_ref)])
    lengths = (50.0, 100.0, 200.0)
    jitted = jax.jit(lambda Q, P: tr.kitti_drift(Q, P, lengths=lengths))
    together = jitted(T_ref, batch)
    mapped = jax.vmap(lambda P: tr.kitti_drift(T_ref, P, lengths=lengths))(batch)
    assert together.translation.shape == (3,) and together.last.shape == (3, 60, 3)
    assert together.count_by_length.shape == (3, 3)
    for b in range(3):
        one = tr.kitti_drift(T_ref, batch[b], lengths=lengths)
        for name in ("translation", "rotation", "translation_by_length", "segment_rotation"):
            assert_close(getattr(together, name)[b], getattr(one, name), atol=1e-12, err_msg=name)
            assert_close(getattr(mapped, name)[b], getattr(one, name), atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(together.last[b], one.last)
    # Batched references too: each with its own segments.
    both = tr.kitti_drift(np.stack([T_ref, batch[1]]), T_est, lengths=lengths)
    assert_close(
        both.translation[1],
        tr.kitti_drift(batch[1], T_est, lengths=lengths).translation,
        atol=1e-12,
    )

    # Gradient with respect to a twist on every estimated pose, against central differences.
    @jax.jit
    def loss(xi, T=T_est):
        drift = tr.kitti_drift(T_ref, jf.se3.retract(T, xi), lengths=lengths)
        return drift.translation + 100 * drift.rotation

    assert_gradient_matches_differences(loss, len(T_est), rng, atol=1e-8)
    # At zero error (the estimate is the reference) the gradient is finite.
    xi = np.zeros((len(T_est), 6))
    assert np.all(np.isfinite(np.asarray(jax.grad(loss)(xi, T_ref))))


def test_kitti_drift_keeps_float32_and_names_bad_arguments(drive):
    T_ref, T_est = drive[0][:800], drive[1][:800]
    drift = tr.kitti_drift(
        T_ref.astype(np.float32), T_est.astype(np.float32), lengths=(100.0, 200.0)
    )
    for leaf in (drift.translation, drift.segment_rotation, drift.lengths):
        assert leaf.dtype == np.float32
    assert drift.last.dtype == drift.first.dtype == drift.count_by_length.dtype == np.int32
    err = devkit_sequence_errors(T_ref, T_est, (100.0, 200.0))
    _, (t_all, r_all) = devkit_summary(err, (100.0, 200.0))
    # float32 (positions ~300 m, errors of centimetres): a few parts in 1e4.
    assert_close(drift.translation, t_all, atol=0, rtol=2e-3)
    assert_close(drift.rotation, r_all, atol=0, rtol=2e-3)
    with pytest.raises(ValueError, match="lengths must be positive finite numbers"):
        tr.kitti_drift(T_ref, T_est, lengths=(100.0, -1.0))
    with pytest.raises(ValueError, match="lengths must be positive finite numbers"):
        tr.kitti_drift(T_ref, T_est, lengths=())
    with pytest.raises(
        ValueError, match="step must be a positive integer number of frames, got 2.5"
    ):
        tr.kitti_drift(T_ref, T_est, step=2.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="got 0"):
        tr.kitti_drift(T_ref, T_est, step=0)
    with pytest.raises(ValueError, match=r"same length N .* \(800, 4, 4\) and \(799, 4, 4\)"):
        tr.kitti_drift(T_ref, T_est[1:])
    with pytest.raises(ValueError, match="at least 2 poses, got 1"):
        tr.kitti_drift(T_ref[:1], T_est[:1])
    with pytest.raises(ValueError, match="lengths must be numbers known before tracing"):
        jax.jit(lambda L: tr.kitti_drift(T_ref, T_est, lengths=L))(jnp.ones(2))


# --- Yaw-only (4-DoF) alignment -------------------------------------------------------------


def yaw_rotation(theta, axis=(0.0, 0.0, 1.0)):
    return Rotation.from_rotvec(theta * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()


def pr746_yaw_alignment(p_est, p_ref):
    """evo pull request #746's yaw-only Umeyama (Zhang and Scaramuzza 2018, eqs. 15-17),
    without scale: `(R, t)` with `p_ref ~ R p_est + t`."""
    a, b = p_est - p_est.mean(0), p_ref - p_ref.mean(0)
    C = a.T @ b  # "rot_C = x_c y_c^T"
    A, B = C[0, 1] - C[1, 0], C[0, 0] + C[1, 1]
    R = yaw_rotation(np.pi / 2 - np.arctan2(B, A))
    return R, p_ref.mean(0) - R @ p_est.mean(0)


def brute_force_yaw(p_est, p_ref, with_scale, axis=(0.0, 0.0, 1.0)):
    """The yaw minimising the residual, translation (and scale) optimal for each yaw, by a 1-D
    search: a grid of 0.5 degrees, then a bounded scalar minimisation around its best."""

    def residual(theta):
        q = p_est @ yaw_rotation(theta, axis).T
        a, b = q - q.mean(0), p_ref - p_ref.mean(0)
        s = max(np.sum(a * b) / np.sum(a * a), 0.0) if with_scale else 1.0
        return np.sum((b - s * a) ** 2)

    grid = np.radians(np.arange(-180, 180, 0.5))
    best = grid[np.argmin([residual(t) for t in grid])]
    found = minimize_scalar(
        residual, bounds=(best - 0.01, best + 0.01), method="bounded", options={"xatol": 1e-12}
    )
    return found.x, found.fun


def aligned_residual(T_ref_est, p_est, p_ref):
    return float(np.sum((p_ref - np.asarray(jf.apply(T_ref_est, p_est))) ** 2))


@pytest.mark.parametrize(
    "dtype", [pytest.param(np.float64, marks=pytest.mark.float64("float64 arrays")), np.float32]
)
@pytest.mark.parametrize("with_scale", [False, True])
def test_yaw_only_alignment_recovers_a_yaw_and_translation(pair, dtype, with_scale):
    T_ref = pair[0]
    S = np.eye(4)
    S[:3, :3] = yaw_rotation(2.5)
    S[:3, 3] = [100.0, -40.0, 3.0]
    T_est = S @ T_ref  # the estimate in a world frame turned about the vertical
    scale = 0.25 if with_scale else 1.0
    T_est[:, :3, 3] *= scale
    T_ref_est, s = tr.align(
        T_ref.astype(dtype), T_est.astype(dtype), yaw_only=True, with_scale=with_scale
    )
    assert T_ref_est.dtype == s.dtype == dtype and T_ref_est.shape == (4, 4)
    tol = 1e-11 if dtype == np.float64 else 3e-4
    expected = np.linalg.inv(S)
    expected[:3, :3] /= scale
    assert_close(s, 1 / scale, atol=0, rtol=tol)
    assert_close(T_ref_est, expected, atol=300 * tol)
    moved = tr.apply_alignment(T_ref_est, T_est.astype(dtype))
    assert float(jnp.max(tr.absolute_pose_error(T_ref.astype(dtype), moved))) < 1e3 * tol
    # The same about another vertical axis: KITTI's cameras have y down.
    S_y = np.eye(4)
    S_y[:3, :3] = yaw_rotation(-1.0, (0, 1, 0))
    S_y[:3, 3] = [1.0, 2.0, 3.0]
    T_ref_y, _ = tr.align(
        T_ref.astype(dtype), (S_y @ T_ref).astype(dtype), yaw_only=True, yaw_axis=(0, -2, 0)
    )
    assert_close(T_ref_y, np.linalg.inv(S_y), atol=300 * tol)


@pytest.mark.float64("compares the yaw-only alignment in float64 with a 1-D search at 1e-8")
def test_yaw_only_alignment_is_the_least_squares_yaw_and_leaves_roll_and_pitch(pair):
    T_ref, T_est = pair  # noisy, scaled by 1.3, in a world frame turned about a tilted axis
    p_ref, p_est = T_ref[:, :3, 3], T_est[:, :3, 3]
    for with_scale in (False, True):
        S, s = tr.align(T_ref, T_est, yaw_only=True, with_scale=with_scale)
        R = np.asarray(S[:3, :3]) / float(s)
        assert_close(R @ [0, 0, 1], [0, 0, 1], atol=1e-14)  # a rotation about z only
        theta, residual = brute_force_yaw(p_est, p_ref, with_scale)
        assert_close(math.atan2(R[1, 0], R[0, 0]), theta, atol=1e-8)
        assert_close(aligned_residual(S, p_est, p_ref), residual, atol=0, rtol=1e-12)
    # evo's pull request #746 gives the same rotation and translation without scale.
    S, _ = tr.align(T_ref, T_est, yaw_only=True)
    R_746, t_746 = pr746_yaw_alignment(p_est, p_ref)
    assert_close(S[:3, :3], R_746, atol=1e-13)
    assert_close(S[:3, 3], t_746, atol=1e-12)
    # With scale it keeps the unconstrained Umeyama scale, which is not the minimiser here.
    S, s = tr.align(T_ref, T_est, yaw_only=True, with_scale=True)
    s_746 = float(tr.align(T_ref, T_est, with_scale=True)[1])
    S_746 = np.eye(4)
    S_746[:3, :3] = s_746 * R_746
    S_746[:3, 3] = p_ref.mean(0) - s_746 * R_746 @ p_est.mean(0)
    assert aligned_residual(S, p_est, p_ref) < aligned_residual(S_746, p_est, p_ref)

    # A reference tilted by a roll: the yaw-only alignment cannot undo it (the full one can).
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("zx", [0.7, 0.2]).as_matrix()  # roll 0.2 after a yaw
    G[:3, 3] = [3.0, 1.0, -2.0]
    T_tilted = G @ T_ref
    full = aligned(T_ref, T_tilted)
    assert float(jnp.max(tr.absolute_pose_error(T_ref, full))) < 1e-9
    S, _ = tr.align(T_ref, T_tilted, yaw_only=True)
    assert_close(np.asarray(S[:3, :3]) @ [0, 0, 1], [0, 0, 1], atol=1e-14)
    yaw = tr.apply_alignment(S, T_tilted)
    assert float(tr.statistics(tr.absolute_pose_error(T_ref, yaw))["rmse"]) > 0.1
    # Each pose's gravity direction (z of the world in the body frame) is left as it was.
    assert_close(
        np.swapaxes(yaw[:, :3, :3], 1, 2)[:, :, 2],
        np.swapaxes(T_tilted[:, :3, :3], 1, 2)[:, :, 2],
        atol=1e-13,
    )


@pytest.mark.float64("compares batched and jitted yaw-only alignments at 1e-13 and gradients")
def test_yaw_only_alignment_batched_jitted_and_differentiable(pair):
    T_ref, T_est = pair
    rng = np.random.default_rng(2)
    batch = np.stack([T_est, noisy(rng, T_est), noisy(rng, T_est)])
    S_batch, s_batch = jax.jit(lambda Q, P: tr.align(Q, P, yaw_only=True, with_scale=True, n=100))(
        T_ref, batch
    )
    assert S_batch.shape == (3, 4, 4) and s_batch.shape == (3,)
    for b in range(3):
        S, s = tr.align(T_ref, batch[b], yaw_only=True, with_scale=True, n=100)
        assert_close(S_batch[b], S, atol=1e-13)
        assert_close(s_batch[b], s, atol=1e-13)

    def loss(xi):
        T = jf.se3.retract(T_est, xi)
        return tr.statistics(tr.absolute_pose_error(T_ref, aligned(T_ref, T, yaw_only=True)))[
            "rmse"
        ]

    assert_gradient_matches_differences(loss, len(T_est), rng, atol=1e-8)
    # Positions on one vertical line: every yaw is optimal; the identity, with finite gradients.
    T_line = np.tile(np.eye(4), (5, 1, 1))
    T_line[:, 2, 3] = np.arange(5.0)
    S, _ = tr.align(T_line, T_line + 0.0, yaw_only=True)
    assert_close(S, np.eye(4), atol=1e-15)
    gradient = jax.grad(lambda T: jnp.sum(tr.align(T_line, T, yaw_only=True)[0]))(T_line)
    assert np.all(np.isfinite(np.asarray(gradient)))


def test_yaw_only_alignment_names_bad_arguments(pair):
    T_ref, T_est = pair
    with pytest.raises(ValueError, match=r"yaw_axis=\(0, 1, 0\) is given without yaw_only=True"):
        tr.align(T_ref, T_est, yaw_axis=(0, 1, 0))
    with pytest.raises(ValueError, match="yaw_only aligns a rotation and a translation"):
        tr.align(T_ref, T_est, yaw_only=True, only_scale=True)
    for bad in [(0, 0, 0), (0, 1), (0, np.nan, 1)]:
        with pytest.raises(ValueError, match="yaw_axis must be three finite numbers"):
            tr.align(T_ref, T_est, yaw_only=True, yaw_axis=bad)  # type: ignore[arg-type]


# --- Association by interpolation ----------------------------------------------------------


def geodesic(T_0, T_1, s):
    """SE(3) geodesic interpolation by SciPy's matrix exponential and logarithm."""
    return T_0 @ np.real(expm(s * logm(np.linalg.inv(T_0) @ T_1)))


def screw_motion(t, xi=(1.5, -0.5, 0.3, 0.4, -0.8, 1.1)):
    """(len(t), 4, 4) poses `T_0 exp(t xi)`: a screw motion at a constant twist (per second)."""
    T_0 = np.eye(4)
    T_0[:3, :3] = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    T_0[:3, 3] = [4.0, -1.0, 2.0]
    return np.stack([T_0 @ np.real(expm(ti * np.asarray(jf.se3.hat(np.asarray(xi))))) for ti in t])


@pytest.mark.float64("compares the interpolated poses in float64 with exact ones at 1e-12")
def test_interpolation_is_exact_on_a_screw_motion_and_evo_agrees_on_rotations():
    rng = np.random.default_rng(6)
    t_est = np.cumsum(rng.uniform(0.03, 0.07, 60))  # the estimate's clock
    t_ref = np.sort(rng.uniform(t_est[0] - 0.2, t_est[-1] + 0.2, 80))  # the reference's
    T_est = screw_motion(t_est)
    i_ref, T_at = tr.associate_interpolated(t_ref, t_est, T_est, max_gap=0.1)
    np.testing.assert_array_equal(i_ref, np.flatnonzero((t_ref >= t_est[0]) & (t_ref <= t_est[-1])))
    assert_close(T_at, screw_motion(t_ref[i_ref]), atol=1e-12)
    # Any two poses of a screw motion interpolate to it (SciPy's expm / logm, independently).
    k = int(np.searchsorted(t_est, t_ref[i_ref[5]])) - 1
    s = (t_ref[i_ref[5]] - t_est[k]) / (t_est[k + 1] - t_est[k])
    assert_close(T_at[5], geodesic(T_est[k], T_est[k + 1], s), atol=1e-12)
    # evo interpolates rotations by slerp, the same; positions on the chord, not on the helix.
    theirs = evo_trajectory(T_est, t_est).interpolate(t_ref[i_ref])
    assert_close(T_at[:, :3, :3], np.stack(theirs.poses_se3)[:, :3, :3], atol=1e-12)
    assert np.max(np.abs(T_at[:, :3, 3] - theirs.positions_xyz)) > 1e-4
    # ... and where the motion between two poses is a translation, positions agree too.
    T_slide = screw_motion(t_est, xi=(1.5, -0.5, 0.3, 0.0, 0.0, 0.0))
    _, T_at = tr.associate_interpolated(t_ref, t_est, T_slide, max_gap=0.1)
    theirs = evo_trajectory(T_slide, t_est).interpolate(t_ref[i_ref])
    assert_close(T_at, np.stack(theirs.poses_se3), atol=1e-12)


@pytest.mark.float64("compares the interpolated poses in float64 at 1e-12")
def test_interpolation_drops_gaps_and_the_ends():
    t_est = np.array([0.0, 0.1, 0.2, 0.3, 1.3, 1.4, 1.5])  # a gap of 1 s after 0.3
    T_est = screw_motion(t_est)
    t_ref = np.array([-0.05, 0.0, 0.15, 0.3, 0.5, 1.0, 1.3, 1.45, 1.5, 1.6])
    i_ref, T_at = tr.associate_interpolated(t_ref, t_est, T_est, max_gap=0.15)
    # Before the start, in the gap and after the end: dropped; at 0.3 and 1.3, next to the
    # gap, the poses themselves.
    np.testing.assert_array_equal(i_ref, [1, 2, 3, 6, 7, 8])
    assert_close(T_at, screw_motion(t_ref[i_ref]), atol=1e-12)
    assert_close(np.asarray(T_at)[[0, 2, 3, 5]], T_est[[0, 3, 4, 6]], atol=1e-15)
    i_ref, _ = tr.associate_interpolated(t_ref, t_est, T_est, max_gap=1.0)
    np.testing.assert_array_equal(i_ref, [1, 2, 3, 4, 5, 6, 7, 8])
    # The offset moves the estimate's clock, as in `associate`.
    i_ref, T_at = tr.associate_interpolated(t_ref, t_est - 7.0, T_est, max_gap=0.15, offset=7.0)
    assert_close(T_at, screw_motion(t_ref[i_ref]), atol=1e-12)
    with pytest.raises(ValueError, match="timestamps_est must increase strictly"):
        tr.associate_interpolated(t_ref, t_est[::-1], T_est)
    with pytest.raises(ValueError, match=r"T_est must have shape \(\.\.\., 7, 4, 4\)"):
        tr.associate_interpolated(t_ref, t_est, T_est[1:])
    with pytest.raises(ValueError, match="max_gap must be >= 0"):
        tr.associate_interpolated(t_ref, t_est, T_est, max_gap=-1.0)
    with pytest.raises(ValueError, match="no reference timestamp lies between estimate poses"):
        tr.associate_interpolated([0.5, 0.9], t_est, T_est, max_gap=0.15)
    with pytest.raises(ValueError, match="timestamps_ref must be finite"):
        tr.associate_interpolated([0.5, np.nan], t_est, T_est)


def test_interpolation_batched_jitted_differentiable_and_float32():
    t_est = np.arange(0.0, 3.0, 0.05)
    t_ref = np.arange(0.01, 3.0, 0.03)
    T_est = screw_motion(t_est)
    batch = np.stack([T_est, screw_motion(t_est, xi=(0.1, 0.2, 0.3, -0.3, 0.2, 0.1))])
    i_ref, T_batch = tr.associate_interpolated(t_ref, t_est, batch)
    assert T_batch.shape == (2, len(i_ref), 4, 4)
    _, T_one = tr.associate_interpolated(t_ref, t_est, batch[1])
    assert_close(T_batch[1], T_one, atol=1e-6)
    # Under jit (concrete timestamps, traced poses) and differentiable in the poses.
    f = jax.jit(lambda T: tr.associate_interpolated(t_ref, t_est, T)[1])
    assert_close(f(T_est), T_batch[0], atol=1e-6)
    gradient = jax.grad(lambda T: jnp.sum(f(T)[..., :3, 3]))(T_est)
    assert np.all(np.isfinite(np.asarray(gradient)))
    _, T_32 = tr.associate_interpolated(t_ref, t_est, T_est.astype(np.float32))
    assert T_32.dtype == np.float32
    assert_close(T_32, screw_motion(t_ref[i_ref]), atol=2e-5)


# --- The command line: kitti, --interpolate, --align-yaw --------------------------------------

# Far from the origin, as UTM coordinates are (float32 resolves 0.5 m there).
UTM = np.array([5.4e5, 4.5e6, 120.0])


def printed_kitti_table(text):
    """`{length or "all": (segments, translation or None, rotation or None)}` as printed."""
    rows = re.findall(r"^ *([0-9.e+]+|all) +([0-9]+) +([0-9.]+|-) +([0-9.]+|-)$", text, re.M)
    return {
        (name if name == "all" else float(name)): (
            int(n),
            None if t == "-" else float(t),
            None if r == "-" else float(r),
        )
        for name, n, t, r in rows
    }


def test_command_line_kitti_prints_the_devkits_numbers_and_plots(tmp_path, drive, capsys):
    T_ref, T_est = (T.copy() for T in drive)
    T_ref[:, :3, 3] += UTM
    T_est[:, :3, 3] += UTM
    io.write_kitti(tmp_path / "ref.txt", T_ref)
    io.write_kitti(tmp_path / "est.txt", T_est)
    pytest.importorskip("matplotlib")
    plot = tmp_path / "kitti.png"
    args = ["kitti", str(tmp_path / "ref.txt"), str(tmp_path / "est.txt")]
    assert tr.main([*args, "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "KITTI odometry drift" in out and "(not aligned), by index" in out
    by_length, (t_all, r_all) = devkit_summary(devkit_sequence_errors(T_ref, T_est))
    table = printed_kitti_table(out)
    assert len(table) == 9
    for length, reported in zip(KITTI_LENGTHS, by_length):
        n, t, r = table[length]
        assert reported is not None and n == reported[2]
        # The printed digits (6 decimals), in float64 whatever the flag says.
        assert abs(t - reported[0]) <= 1.001e-6 and abs(r - reported[1]) <= 1.001e-6
    assert abs(table["all"][1] - t_all) <= 1.001e-6 and abs(table["all"][2] - r_all) <= 1.001e-6
    assert plot.stat().st_size > 10_000
    # Other lengths and first frames; a length with fewer than 3 segments is not reported.
    path = np.sum(np.linalg.norm(np.diff(T_ref[:, :3, 3], axis=0), axis=-1))
    lengths = (50.0, float(math.floor(path) - 2), float(math.floor(path) + 100))
    assert tr.main([*args, "--lengths", *(f"{x:g}" for x in lengths), "--step", "5"]) == 0
    out = capsys.readouterr().out
    err = devkit_sequence_errors(T_ref, T_est, lengths, 5)
    by_length, (t_all, r_all) = devkit_summary(err, lengths)
    table = printed_kitti_table(out)
    assert table[lengths[2]] == (0, None, None) and table[lengths[1]][1:] == (None, None)
    assert 0 < table[lengths[1]][0] < 3 and table[50.0][0] == by_length[0][2]
    assert abs(table[50.0][1] - by_length[0][0]) <= 1.001e-6
    assert abs(table["all"][1] - t_all) <= 1.001e-6 and "fewer than 3 segments" in out
    # No segment at all: an error.
    assert tr.main([*args, "--lengths", "1e6"]) == 1
    assert "no segment of lengths 1e+06 m fits in the reference's path" in capsys.readouterr().err


def interpolated_and_yaw_aligned(t_ref, T_ref, t_est, T_est, max_gap):
    """The reference's APE after interpolation and yaw-only alignment, independently: the
    bracketing by a loop, SciPy's expm / logm, evo pull request #746's yaw."""
    kept, T_at = [], []
    for k, t in enumerate(t_ref):
        j = int(np.searchsorted(t_est, t))
        if j < len(t_est) and t_est[j] == t:
            kept.append(k)
            T_at.append(T_est[j])
        elif 0 < j < len(t_est) and t_est[j] - t_est[j - 1] <= max_gap:
            kept.append(k)
            s = (t - t_est[j - 1]) / (t_est[j] - t_est[j - 1])
            T_at.append(geodesic(T_est[j - 1], T_est[j], s))
    T_ref, T_at = T_ref[kept], np.stack(T_at)
    R, t = pr746_yaw_alignment(T_at[:, :3, 3], T_ref[:, :3, 3])
    errors = np.linalg.norm(T_ref[:, :3, 3] - (T_at[:, :3, 3] @ R.T + t), axis=-1)
    return len(kept), {
        "rmse": np.sqrt(np.mean(errors**2)),
        "mean": np.mean(errors),
        "median": np.median(errors),
        "std": np.std(errors),
        "min": np.min(errors),
        "max": np.max(errors),
        "sse": np.sum(errors**2),
    }


def test_command_line_interpolates_and_aligns_the_yaw(tmp_path, pair, capsys):
    rng = np.random.default_rng(8)
    T_ref = pair[0].copy()
    T_ref[:, :3, 3] += UTM
    t_ref = 1.7e9 + 0.05 * np.arange(len(T_ref))
    # The estimate: another clock (a hole of a second in it), another world frame about the
    # vertical, noise.
    t_est = np.sort(rng.uniform(t_ref[0] - 0.1, t_ref[-1] + 0.1, 150))
    t_est = t_est[(t_est < t_ref[40]) | (t_est > t_ref[40] + 1.0)]
    i_near = np.searchsorted(t_ref, t_est).clip(1, len(t_ref) - 1)
    T_est = noisy(rng, T_ref[i_near], 0.02, 0.01)
    G = np.eye(4)
    G[:3, :3] = yaw_rotation(0.8)
    G[:3, 3] = [10.0, -3.0, 2.0]
    T_est = G @ T_est
    io.write_tum(tmp_path / "ref.txt", t_ref, T_ref)
    io.write_tum(tmp_path / "est.txt", t_est, T_est)
    files = [str(tmp_path / "ref.txt"), str(tmp_path / "est.txt")]
    options = ["--interpolate", "--max-gap", "0.5", "--align-yaw"]
    n, theirs = interpolated_and_yaw_aligned(t_ref, T_ref, t_est, T_est, 0.5)
    assert 80 < n < len(T_ref) - 15  # the hole and the ends dropped
    for out in [
        (tr.main(["ape", *files, *options]), capsys.readouterr().out)[1],
        run_program(["-m", "jaxframes.trajectory", "ape", *files, *options], tmp_path),
    ]:
        assert "(with yaw-only Umeyama alignment, 4-DoF)" in out
        assert f"{n} of {len(T_ref)} reference poses, the estimate interpolated" in out
        ours = printed_statistics(out)
        assert ours.keys() == theirs.keys()
        for name, value in theirs.items():
            assert abs(ours[name] - value) <= 1.001e-6, (name, ours[name], value)
    # RPE and KITTI take the same options, with the scale too.
    assert tr.main(["rpe", *files, *options, "-s", "-d", "3"]) == 0
    assert "(with yaw-only Umeyama alignment and scale, 5-DoF)" in capsys.readouterr().out
    assert tr.main(["kitti", *files, "--interpolate", "--lengths", "2", "4"]) == 0
    assert "reference poses, the estimate interpolated" in capsys.readouterr().out
    # Options without the one they belong to are mistakes.
    io.write_kitti(tmp_path / "ref.kitti", T_ref)
    for bad, message in [
        (["--max-gap", "0.2"], "--max-gap goes with --interpolate"),
        (["--interpolate", "--max-diff", "0.1"], "with --interpolate the limit is --max-gap"),
        (["--yaw-axis", "0", "1", "0"], "--yaw-axis goes with --align-yaw"),
    ]:
        assert tr.main(["ape", *files, *bad]) == 1
        assert message in capsys.readouterr().err
    assert (
        tr.main(["ape", str(tmp_path / "ref.kitti"), str(tmp_path / "ref.kitti"), "--interpolate"])
        == 1
    )
    assert "--interpolate needs timestamps" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        tr.main(["kitti", "--help"])
    assert done.value.code == 0
    assert "--lengths" in capsys.readouterr().out
