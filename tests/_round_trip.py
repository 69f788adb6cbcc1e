"""Every file format and NumPy converter, read -> write -> read, with numbers float32 cannot
hold: `check_every_format(folder)` asserts float64 results, exact values and byte-identical
files. test_io.py runs it in the test process and in a fresh interpreter with JAX's defaults
(float64 off), so a global flag can never hide a precision loss.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import jaxframes.convert as cv
from jaxframes import io

# Each needs float64: 1 + 1e-10 and 7 digits after 7 before the point are lost in float32,
# 1e-300 underflows, and 5e-324 is float64's smallest subnormal.
HARD = ["1.0000000001", "1234567.123456789", "1e-300", "-2.5e-17", "5e-324", "0.1"]
NS = [1403636579758555392, 1403636579763555328, 9007199254740993]  # > 2**53: int64 only


def _same(actual, expected_text_or_values) -> None:
    """`actual` is a float64 array holding exactly the given numbers (texts parsed by float)."""
    expected = np.asarray(
        [float(x) if isinstance(x, str) else x for x in np.ravel(expected_text_or_values)]
    )
    assert actual.dtype == np.float64, actual.dtype
    np.testing.assert_array_equal(np.ravel(actual), expected)
    assert np.ravel(actual).view(np.int64).tolist() == expected.view(np.int64).tolist()


def _stable(path: Path, read, write, arrays_of) -> None:
    """read -> write -> read gives the same bits, and a second write the same bytes."""
    first = read(path)
    again_path = path.with_name(path.name + ".again")
    write(again_path, first)
    second = read(again_path)
    for a, b in zip(arrays_of(first), arrays_of(second), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    third_path = path.with_name(path.name + ".third")
    write(third_path, second)
    assert third_path.read_bytes() == again_path.read_bytes()


def check_tum(folder: Path) -> None:
    t, x, y, z, qx, qy, qz, qw = (
        ["1.0000000001", "1234567.123456789", "1300000000.123456789"],
        HARD[:3],
        HARD[3:],
        ["1e-300", "0.5", "-7.25"],
        ["0.1", "1e-300", "0.0"],
        ["0.2", "0.3", "-1.0000000001"],
        ["-0.3", "0.0", "1e-300"],
        ["1.0000000001", "0.9", "0.0"],
    )
    rows = list(zip(t, x, y, z, qx, qy, qz, qw, strict=True))
    path = folder / "hard.tum"
    path.write_text(
        "# timestamp tx ty tz qx qy qz qw\n" + "".join(" ".join(r) + "\n" for r in rows)
    )
    stamps, positions, q_wxyz = io.read_tum(path, frames=False)
    _same(stamps, t)
    _same(positions, [r[1:4] for r in rows])
    _same(q_wxyz, [[r[7], r[4], r[5], r[6]] for r in rows])
    _stable(path, lambda p: io.read_tum(p, frames=False), lambda p, a: io.write_tum(p, *a), list)
    # Frames: the timestamps and positions as written, the rotation of the normalised
    # quaternion (SciPy's, to a few float64 eps).
    stamps, T = io.read_tum(path)
    _same(stamps, t)
    _same(T[:, :3, 3], [r[1:4] for r in rows])
    assert T.dtype == np.float64
    q_xyzw = np.asarray([[float(v) for v in r[4:]] for r in rows])
    expected = Rotation.from_quat(q_xyzw / np.linalg.norm(q_xyzw, axis=-1, keepdims=True))
    np.testing.assert_allclose(T[:, :3, :3], expected.as_matrix(), rtol=0, atol=2e-15)
    # A write of the frames reads back to the same positions, bit for bit.
    io.write_tum(folder / "frames.tum", stamps, T)
    stamps_back, T_back = io.read_tum(folder / "frames.tum")
    assert stamps_back.tobytes() == stamps.tobytes()
    assert T_back[:, :3, 3].tobytes() == T[:, :3, 3].tobytes()
    np.testing.assert_allclose(T_back, T, rtol=0, atol=2e-15)


def check_kitti(folder: Path) -> None:
    numbers = [HARD * 2, [HARD[-1 - k] for k in range(6)] * 2]
    path = folder / "hard.kitti"
    path.write_text("".join(" ".join(row) + "\n" for row in numbers))
    T = io.read_kitti(path)
    _same(T[:, :3, :], numbers)
    _same(T[:, 3, :], [0.0, 0.0, 0.0, 1.0] * 2)
    _stable(path, io.read_kitti, io.write_kitti, lambda T: [T])


def check_euroc(folder: Path) -> None:
    rows = [
        [str(NS[0]), *HARD[:3], "1.0000000001", *HARD[3:], "0.25", "-1e-300"],
        [str(NS[1]), *HARD[3:], "0.5", *HARD[:3], "1e300", "3.0"],
        [str(NS[2]), "0", "0", "0", "1", "0", "0", "0", "0", "0"],
    ]
    path = folder / "hard.csv"
    path.write_text(
        "#timestamp [ns],x,y,z,qw,qx,qy,qz,a,b\n" + "".join(",".join(r) + "\n" for r in rows)
    )
    t_ns, positions, q_wxyz, extra = io.read_euroc(path, frames=False)
    assert t_ns.dtype == np.int64 and t_ns.tolist() == NS
    _same(positions, [r[1:4] for r in rows])
    _same(q_wxyz, [r[4:8] for r in rows])
    _same(extra, [r[8:] for r in rows])
    _stable(
        path,
        lambda p: io.read_euroc(p, frames=False),
        lambda p, a: io.write_euroc(p, *a[:3], extra=a[3]),
        list,
    )
    t_ns, T = io.read_euroc(path)
    assert t_ns.tolist() == NS and T.dtype == np.float64
    _same(T[:, :3, 3], [r[1:4] for r in rows])


def check_colmap(folder: Path) -> None:
    (folder / "cameras.txt").write_text(
        "1 PINHOLE 640 480 1234.5678901234567 1.0000000001 320.123456789012 240.98765432101234\n"
        "2 OPENCV 640 480 500.000000001 500 320.5 240.5 1e-300 -2.5e-17 5e-324 0.1\n"
        "3 OPENCV_FISHEYE 640 480 1 2 3 4 1.0000000001 1e-300 0 0\n"
    )
    cameras = io.read_colmap_cameras(folder / "cameras.txt")
    _same(
        cameras[1].params,
        "1234.5678901234567 1.0000000001 320.123456789012 240.98765432101234".split(),
    )
    _same(cameras[2].params, ["500.000000001", "500", "320.5", "240.5", *HARD[2:5], "0.1"])
    _stable(
        folder / "cameras.txt",
        io.read_colmap_cameras,
        io.write_colmap_cameras,
        lambda c: [x.params for x in c.values()],
    )
    # OpenCV's K and distortion and back: float64 NumPy, every bit of the parameters kept.
    for camera in (cameras[1], cameras[2]):
        K, distortion, _ = cv.from_colmap_camera(camera)
        assert isinstance(K, np.ndarray) and K.dtype == np.float64
        assert distortion is None or distortion.dtype == np.float64
        back = cv.to_colmap_camera(K, camera.width, camera.height, distortion=distortion)
        assert back.model == camera.model
        assert back.params.tobytes() == camera.params.tobytes()
    (folder / "images.txt").write_text(
        "1 1.0000000001 1e-300 -2.5e-17 0.1 1234567.123456789 5e-324 -7.25 1 a b.png\n"
        "1.0000000001 1234567.123456789 7 1e-300 0.5 -1\n"
        "2 0 1 0 0 0 0 0 2 c.png\n"
        "\n"
    )
    images = io.read_colmap_images(folder / "images.txt")
    _same(images[1].qvec, ["1.0000000001", "1e-300", "-2.5e-17", "0.1"])
    _same(images[1].tvec, ["1234567.123456789", "5e-324", "-7.25"])
    _same(images[1].xys, [["1.0000000001", "1234567.123456789"], ["1e-300", "0.5"]])
    assert images[1].point3D_ids.tolist() == [7, -1] and images[1].name == "a b.png"
    _stable(
        folder / "images.txt",
        io.read_colmap_images,
        io.write_colmap_images,
        lambda images: [a for i in images.values() for a in (i.qvec, i.tvec, i.xys, i.point3D_ids)],
    )


def check_scipy(folder: Path) -> None:
    del folder
    import scipy

    # SciPy >= 1.14 holds N-dimensional rotations; older SciPy one stack.
    batch = (2, 3) if np.lib.NumpyVersion(scipy.__version__) >= "1.14.0" else (6,)
    rotation = Rotation.from_rotvec(np.random.default_rng(0).normal(size=batch + (3,)))
    R = cv.from_scipy_rotation(rotation)
    assert isinstance(R, np.ndarray) and R.dtype == np.float64 and R.shape == batch + (3, 3)
    assert R.tobytes() == rotation.as_matrix().tobytes()
    back = cv.to_scipy_rotation(R)
    assert back.as_matrix().tobytes() == Rotation.from_matrix(R).as_matrix().tobytes()


def check_every_format(folder: str | Path) -> None:
    folder = Path(folder)
    for check in (check_tum, check_kitti, check_euroc, check_colmap, check_scipy):
        check(folder)
