"""Tests of `jaxframes.io` on small files the tests write, against evo's readers and the
formats' documented layouts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _round_trip import check_every_format
from _samples import assert_close, rigid_frames, tol
from scipy.spatial.transform import Rotation

import jaxframes.convert as cv
from jaxframes import io

evo_file_interface = pytest.importorskip("evo.tools.file_interface")


@pytest.fixture
def trajectory():
    rng = np.random.default_rng(0)
    T = rigid_frames(rng, 50)
    t = 1.3e9 + np.cumsum(rng.uniform(0.01, 0.05, 50))
    return t, T


def test_tum_round_trip_is_exact_and_byte_stable(tmp_path, trajectory):
    t, T = trajectory
    first, second = tmp_path / "a.txt", tmp_path / "b.txt"
    io.write_tum(first, t, T)
    t_read, T_read = io.read_tum(first)
    assert t_read.dtype == T_read.dtype == np.float64
    np.testing.assert_array_equal(t_read, t)  # repr precision: the same bits
    np.testing.assert_array_equal(T_read[:, :3, 3], T[:, :3, 3])
    # The rotation through a quaternion and back: a few float64 eps.
    assert_close(T_read, T, atol=2e-15)
    # A second write of what was read is byte-identical.
    io.write_tum(second, *io.read_tum(first, frames=False))
    assert first.read_bytes() == second.read_bytes()


def test_tum_matches_the_format_scipy_and_evo(tmp_path, trajectory):
    R = Rotation.from_rotvec([0.1, -0.2, 0.3])
    qx, qy, qz, qw = R.as_quat()  # SciPy: xyzw, as TUM
    path = tmp_path / "one.txt"
    path.write_text(f"# a comment\n\n1.5 1 2 3 {qx} {qy} {qz} {qw}\n")
    t, T = io.read_tum(path)
    assert t.tolist() == [1.5]
    assert_close(T[0, :3, :3], R.as_matrix(), atol=1e-15)
    assert_close(T[0, :3, 3], [1.0, 2.0, 3.0], atol=0)
    # evo reads what we write as the same poses.
    io.write_tum(path, *trajectory)
    evo = evo_file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_array_equal(evo.timestamps, trajectory[0])
    # evo's own quaternion-to-matrix conversion: a few float64 eps apart.
    assert_close(np.stack(evo.poses_se3), trajectory[1], atol=1e-14)


def test_write_tum_checks_shapes(tmp_path):
    with pytest.raises(ValueError, match=r"\(3, 4, 4\) to match 3 timestamps, got \(2, 4, 4\)"):
        io.write_tum(tmp_path / "x.txt", np.zeros(3), np.broadcast_to(np.eye(4), (2, 4, 4)))
    with pytest.raises(ValueError, match=r"quaternions_wxyz \(3, 4\) to match 3 timestamps"):
        io.write_tum(tmp_path / "x.txt", np.zeros(3), np.zeros((3, 3)), np.zeros((2, 4)))


def test_kitti_round_trip_layout_and_evo(tmp_path, trajectory):
    _, T = trajectory
    # A slightly non-orthonormal matrix, as estimators write, is kept as written.
    T[3, :3, :3] *= 1.0 + 1e-9
    first, second = tmp_path / "a.txt", tmp_path / "b.txt"
    io.write_kitti(first, T)
    np.testing.assert_array_equal(io.read_kitti(first), T)
    io.write_kitti(second, io.read_kitti(first))
    assert first.read_bytes() == second.read_bytes()
    # The documented layout: r11 r12 r13 tx r21 ... tz, row-major.
    row = [float(x) for x in first.read_text().splitlines()[0].split()]
    np.testing.assert_array_equal(np.reshape(row, (3, 4)), T[0, :3])
    evo = evo_file_interface.read_kitti_poses_file(str(first))
    np.testing.assert_array_equal(np.stack(evo.poses_se3), T)


def test_euroc_round_trip_keeps_nanoseconds_and_extra_columns(tmp_path, trajectory):
    _, T = trajectory
    rng = np.random.default_rng(1)
    # Nanoseconds since the epoch: beyond float64's integers (2**53 ~ 9e15).
    t_ns = 1403636579758555392 + np.cumsum(rng.integers(4_000_000, 6_000_000, len(T)))
    extra = rng.normal(size=(len(T), 9))
    first, second = tmp_path / "a.csv", tmp_path / "b.csv"
    io.write_euroc(first, t_ns, T, extra=extra)
    t_read, T_read = io.read_euroc(first)
    assert t_read.dtype == np.int64 and T_read.dtype == np.float64
    np.testing.assert_array_equal(t_read, t_ns)
    assert_close(T_read, T, atol=2e-15)
    io.write_euroc(second, *io.read_euroc(first, frames=False)[:3], extra=extra)
    assert first.read_bytes() == second.read_bytes()
    assert first.read_text().startswith("#timestamp [ns],p_RS_R_x [m],")
    assert "b_a_RS_S_z [m s^-2]" in first.read_text().splitlines()[0]
    t_raw, p_raw, q_raw, extra_raw = io.read_euroc(first, frames=False)
    np.testing.assert_array_equal(extra_raw, extra)
    # evo reads the same poses (its timestamps are float seconds).
    evo = evo_file_interface.read_euroc_csv_trajectory(str(first))
    assert_close(np.stack(evo.poses_se3), T, atol=1e-14)
    assert_close(evo.timestamps, t_ns / 1e9, atol=0)


def test_euroc_reads_the_dataset_layout(tmp_path):
    # Two lines in the layout of EuRoC's state_groundtruth_estimate0/data.csv, with spaces.
    path = tmp_path / "data.csv"
    path.write_text(
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [],"
        " q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x"
        " [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2],"
        " b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n"
        "1403636580838555648,4.688319,-1.786938,0.783338,0.534108,-0.153029,-0.827383,"
        "-0.082152,-0.027876,0.033207,0.800006,-0.003172,0.021267,0.078502,-0.025266,"
        "0.136696,0.075593\n"
        "1403636580843555328, 4.688177, -1.786770, 0.787350, 0.534640, -0.152990, -0.826976,"
        " -0.082863, -0.029272, 0.033992, 0.804771, -0.003172, 0.021267, 0.078502, -0.025266,"
        " 0.136696, 0.075593\n"
    )
    t_ns, T = io.read_euroc(path)
    assert t_ns.tolist() == [1403636580838555648, 1403636580843555328]
    q = np.array([0.534108, -0.153029, -0.827383, -0.082152])
    expected = Rotation.from_quat(q[[1, 2, 3, 0]] / np.linalg.norm(q)).as_matrix()
    assert_close(T[0, :3, :3], expected, atol=1e-15)
    assert_close(T[1, :3, 3], [4.688177, -1.786770, 0.787350], atol=0)


def test_write_euroc_wants_integer_nanoseconds(tmp_path):
    with pytest.raises(TypeError, match=r"timestamps_ns must be integers"):
        io.write_euroc(tmp_path / "e.csv", np.array([1.5]), np.eye(4)[None])


COLMAP_CAMERAS = """\
# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 3
1 SIMPLE_PINHOLE 3072 2304 2559.81 1536 1152
2 PINHOLE 3072 2304 2560.56 2560.56 1536 1152
3 OPENCV 640 480 500.5 501.25 320.5 240.25 -0.1 0.01 0.001 -0.002
"""

COLMAP_IMAGES = """\
# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
#   POINTS2D[] as (X, Y, POINT3D_ID)
# Number of images: 3, mean observations per image: 1.0
1 0.851773 0.0165051 0.503764 -0.142941 -0.737434 1.02973 3.74354 1 P1180141.JPG
2362.39 248.498 58396 1784.7 268.254 59027 1784.7 268.254 -1
2 0.851765 0.0125356 0.504431 -0.143046 -0.734622 1.01765 3.74131 2 my image.png

3 1 0 0 0 0 0 0 3 third.jpg
10.5 20.25 7
"""


COLMAP_POINTS3D = """# 3D point list with one line of data per point:
#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)
# Number of points: 3, mean track length: 3.3334
63390 1.67241 0.292931 0.609726 115 121 122 1.33927 16 6542 15 7345 6 6714 14 7227
63376 2.01848 0.108877 -0.0260841 102 209 250 1.73449 16 6519 15 7322 14 7212 8 3991
7 -0.5 1e-3 2 0 0 255 0
"""


def test_colmap_points3D_reads_the_documented_layout(tmp_path):
    (tmp_path / "points3D.txt").write_text(COLMAP_POINTS3D)
    points = io.read_colmap_points3D(tmp_path / "points3D.txt")
    assert list(points) == [63390, 63376, 7]
    first, _, last = points.values()
    np.testing.assert_array_equal(first.xyz, [1.67241, 0.292931, 0.609726])
    assert first.rgb.tolist() == [115, 121, 122] and first.error == 1.33927
    assert first.image_ids.tolist() == [16, 15, 6, 14]
    assert first.point2D_idxs.tolist() == [6542, 7345, 6714, 7227]
    assert last.image_ids.shape == (0,) and last.point2D_idxs.dtype == np.int64


BAL = (
    """2 3 4
0 0 -385.989990234375 387.1199951171875
1 0 -38.43 492.1
1 1 10.5 -3.25
0 2 1e-3 2
"""
    + "\n".join(str(0.5 * k - 3) for k in range(27))
    + "\n"
)


@pytest.mark.parametrize("suffix", ("", ".bz2"))
def test_bal_reads_its_layout_and_round_trips(tmp_path, suffix):
    import bz2

    path = tmp_path / f"problem.txt{suffix}"
    path.write_bytes(bz2.compress(BAL.encode()) if suffix else BAL.encode())
    problem = io.read_bal(path)
    assert problem.cameras.shape == (2, 9) and problem.points.shape == (3, 3)
    np.testing.assert_array_equal(problem.cameras[1], [0.5 * k - 3 for k in range(9, 18)])
    np.testing.assert_array_equal(problem.points[2], [0.5 * k - 3 for k in range(24, 27)])
    assert problem.camera_index.tolist() == [0, 1, 1, 0]
    assert problem.point_index.tolist() == [0, 0, 1, 2]
    np.testing.assert_array_equal(problem.observations[0], [-385.989990234375, 387.1199951171875])
    first, second = tmp_path / f"1.txt{suffix}", tmp_path / f"2.txt{suffix}"
    io.write_bal(first, problem)
    io.write_bal(second, io.read_bal(first))
    assert first.read_bytes() == second.read_bytes()
    again = io.read_bal(first)
    for name in ("cameras", "points", "camera_index", "point_index", "observations"):
        np.testing.assert_array_equal(getattr(again, name), getattr(problem, name))


def test_colmap_text_model_reads_the_documented_layout(tmp_path):
    (tmp_path / "cameras.txt").write_text(COLMAP_CAMERAS)
    (tmp_path / "images.txt").write_text(COLMAP_IMAGES)
    cameras = io.read_colmap_cameras(tmp_path / "cameras.txt")
    assert list(cameras) == [1, 2, 3]
    assert cameras[2].model == "PINHOLE" and (cameras[2].width, cameras[2].height) == (3072, 2304)
    np.testing.assert_array_equal(cameras[1].params, [2559.81, 1536, 1152])
    images = io.read_colmap_images(tmp_path / "images.txt")
    assert list(images) == [1, 2, 3]
    first, second, third = images.values()
    assert first.name == "P1180141.JPG" and second.name == "my image.png"
    np.testing.assert_array_equal(first.qvec, [0.851773, 0.0165051, 0.503764, -0.142941])
    np.testing.assert_array_equal(first.point3D_ids, [58396, 59027, -1])
    np.testing.assert_array_equal(first.xys[1], [1784.7, 268.254])
    assert second.xys.shape == (0, 2) and second.point3D_ids.shape == (0,)  # empty line is data
    assert third.camera_id == 3 and third.point3D_ids.tolist() == [7]
    # The pose is COLMAP's world-to-camera one: p_cam = R(q) p_world + t (a JAX conversion, in
    # JAX's default float).
    T_cam_world = np.asarray(cv.from_colmap_qvec_tvec(first.qvec, first.tvec))
    q = first.qvec / np.linalg.norm(first.qvec)
    R = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    p_world = np.array([0.3, -0.2, 1.0])
    p_cam = T_cam_world[:3, :3] @ p_world + T_cam_world[:3, 3]
    atol = 1e-15 if T_cam_world.dtype == np.float64 else 4 * tol(np.float32)
    assert_close(p_cam, R @ p_world + first.tvec, atol=atol)


def test_colmap_round_trips_are_byte_stable(tmp_path):
    (tmp_path / "cameras.txt").write_text(COLMAP_CAMERAS)
    (tmp_path / "images.txt").write_text(COLMAP_IMAGES)
    (tmp_path / "points3D.txt").write_text(COLMAP_POINTS3D)
    for name, read, write in [
        ("cameras", io.read_colmap_cameras, io.write_colmap_cameras),
        ("images", io.read_colmap_images, io.write_colmap_images),
        ("points3D", io.read_colmap_points3D, io.write_colmap_points3D),
    ]:
        first, second = tmp_path / f"{name}_1.txt", tmp_path / f"{name}_2.txt"
        original = read(tmp_path / f"{name}.txt")
        write(first, original)
        again = read(first)
        write(second, again)
        assert first.read_bytes() == second.read_bytes()
        for a, b in zip(original.values(), again.values()):
            for field in a.__dataclass_fields__:
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_every_format_round_trips_exactly(tmp_path):
    check_every_format(tmp_path)


def test_every_format_round_trips_exactly_under_jax_defaults(tmp_path):
    # A fresh interpreter with JAX's default configuration (float64 off), whatever this
    # process runs with.
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64", "JAXFRAMES_TEST_X64")}
    tests = Path(__file__).parent
    script = (
        "import sys, jax, jax.numpy as jnp\n"
        f"sys.path.insert(0, {str(tests)!r})\n"
        "from _round_trip import check_every_format\n"
        "assert not jax.config.jax_enable_x64 and jnp.asarray(1.0).dtype == jnp.float32\n"
        f"check_every_format({str(tmp_path)!r})\n"
        "print('exact')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "exact"


# Parameter counts of COLMAP's camera models, from COLMAP's documentation ("Camera Models").
COLMAP_COUNTS = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 4,
    "RADIAL": 5,
    "OPENCV": 8,
    "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12,
    "FOV": 5,
    "SIMPLE_RADIAL_FISHEYE": 4,
    "RADIAL_FISHEYE": 5,
    "THIN_PRISM_FISHEYE": 12,
}


@pytest.mark.parametrize(("model", "count"), COLMAP_COUNTS.items())
def test_colmap_models_have_their_documented_parameters(tmp_path, model, count):
    path = tmp_path / "cameras.txt"
    params = " ".join(str(k + 1.5) for k in range(count))
    path.write_text(f"1 {model} 640 480 {params}\n")
    assert io.read_colmap_cameras(path)[1].params.tolist() == [k + 1.5 for k in range(count)]
    for wrong in (count - 1, count + 1):
        path.write_text(f"1 {model} 640 480 " + " 1" * wrong + "\n")
        with pytest.raises(ValueError, match=rf"f?:1: camera model {model} has {count} param"):
            io.read_colmap_cameras(path)
    # An unknown (newer) model is read as it is.
    path.write_text("1 SOME_NEW_MODEL 640 480 1 2 3\n")
    assert io.read_colmap_cameras(path)[1].params.tolist() == [1.0, 2.0, 3.0]


TUM = "# header\n"
KITTI = "1 0 0 0 0 1 0 0 0 0 1 0\n# comment\n"
EUROC = "#timestamp,x\n0,0,0,0,1,0,0,0\n"
POSE = "1 1 0 0 0 0 0 0 1 a.png\n"


@pytest.mark.parametrize(
    ("read", "text", "message"),
    [
        (io.read_tum, TUM + "1 2 3 4 5 6 7\n", r"f:2: expected 8 numbers, got 7"),
        (io.read_tum, TUM + "1 2 3 4 5 6 7 x\n", r"f:2: not a number: 'x'"),
        (io.read_tum, TUM + "1 2 3 4 5 6 7 nan\n", r"f:2: non-finite number 'nan'"),
        (io.read_tum, TUM + "1 2 3 4 0 0 0 0\n", r"f:2: the quaternion has norm 0"),
        (io.read_kitti, KITTI + "1 0 0 0 0 1 0 0 0 0 1\n", r"f:3: expected 12 numbers, got 11"),
        (io.read_kitti, KITTI + "1 0 0 0 0 1 0 0 0 0 1 y\n", r"f:3: not a number: 'y'"),
        (io.read_euroc, EUROC + "1,2,3,4,1,0,0\n", r"f:3: expected at least 8 numbers, got 7"),
        (io.read_euroc, EUROC + "1.5,2,3,4,1,0,0,0\n", r"f:3: the timestamp must be an int"),
        (io.read_euroc, EUROC + "1,2,3,4,1,0,0,0,5\n", r"f:3: 9 numbers, but line 2 has 8"),
        (io.read_euroc, EUROC + "1,2,3,4,0,0,0,0\n", r"f:3: the quaternion has norm 0"),
        (
            io.read_colmap_cameras,
            "1 PINHOLE 9 9 1 1 1\n",
            r"f:1: camera model PINHOLE has 4 parameters \(fx, fy, cx, cy\), got 3",
        ),
        (io.read_colmap_cameras, "1 PINHOLE 9.5 9 1 1 1 1\n", r"f:1: WIDTH must be an integer"),
        (io.read_colmap_cameras, "1 PINHOLE 9 9 1 1 1 z\n", r"f:1: PARAMS: not a number: 'z'"),
        (io.read_colmap_cameras, "1 PINHOLE 9\n", r"f:1: expected CAMERA_ID MODEL WIDTH HEIG"),
        (io.read_colmap_cameras, "1 PINHOLE 9 9 1 1 1 1\n" * 2, r"f:2: CAMERA_ID 1 appears t"),
        (io.read_colmap_images, "1 1 0 0 0 0 0 0 1\n\n", r"f:1: expected IMAGE_ID QW QX QY QZ"),
        (io.read_colmap_images, POSE + "1 2\n", r"f:2: POINTS2D\[\] must be X Y POINT3D_ID"),
        (io.read_colmap_images, POSE + "1 2 3.5\n", r"f:2: POINT3D_ID must be an integer"),
        (io.read_colmap_images, POSE, r"f:1: image 1 has no keypoint line"),
        (io.read_colmap_images, POSE.replace("1 1", "1 0", 1) + "\n", r"f:1: the quaternion ha"),
        (io.read_colmap_images, (POSE + "\n") * 2, r"f:3: IMAGE_ID 1 appears twice"),
        (io.read_bal, "2 3\n", r"f:1: expected the header n p m"),
        (io.read_bal, "1 1 x\n", r"f:1: the header's n p m must be an integer"),
        (io.read_bal, "1 1 2\n0 0 1 2\n", r"f:2: the file ends after 1 of 2 observations"),
        (io.read_bal, "1 1 1\n0 0 1\n", r"f:2: expected camera point x y"),
        (io.read_bal, "1 1 1\n0 1 1 2\n", r"f:2: camera 0 / point 1 outside the 1 cameras"),
        (io.read_bal, "1 1 1\n0 0 1 z\n", r"f:2: not a number: 'z'"),
        (io.read_bal, "1 1 1\n0 0 1 2\n" + "1\n" * 11, r"f:13: 11 parameters, expected 9 n"),
        (io.read_bal, "1 1 1\n0 0 1 2\n" + "1\n" * 13, r"f:15: more than the 12 parameters"),
        (io.read_colmap_points3D, "1 0 0 0 1 2 3\n", r"f:1: expected POINT3D_ID X Y Z R G B"),
        (io.read_colmap_points3D, "1 0 0 z 1 2 3 0\n", r"f:1: X Y Z: not a number: 'z'"),
        (io.read_colmap_points3D, "1 0 0 0 1 2 256 0\n", r"f:1: R G B must be in 0-255"),
        (io.read_colmap_points3D, "1 0 0 0 1 2.5 3 0\n", r"f:1: R G B must be an integer"),
        (io.read_colmap_points3D, "1 0 0 0 1 2 3 0 4\n", r"f:1: TRACK\[\] must be IMAGE_ID POI"),
        (io.read_colmap_points3D, "1 0 0 0 1 2 3 0 4 x\n", r"f:1: TRACK\[\] must be an integer"),
        (io.read_colmap_points3D, "1 0 0 0 1 2 3 0\n" * 2, r"f:2: POINT3D_ID 1 appears twice"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path, read, text, message):
    path = tmp_path / "f"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read(path)
