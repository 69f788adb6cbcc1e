"""Trajectory, reconstruction and pose-graph files: TUM, KITTI, EuRoC, COLMAP's models (text
and binary files, and a model directory), BAL's bundle-adjustment problems, and 3D and planar
pose graphs in g2o's and TORO's (GTSAM's `load3D` and `load2D`) formats.

Readers return NumPy arrays (files are host data; pass them to jaxframes functions as they
are): float64 numbers and int64 ids and nanosecond timestamps. Readers and writers compute on
the host in float64 NumPy, whatever `jax_enable_x64` says. Writers print floats with `repr`
precision, so a written file reads back to the same bits and a second write is byte-identical.
A malformed line raises `ValueError` naming the file and the line number; only comment lines
(`#`) and, outside COLMAP's two-line image records, blank lines are skipped. COLMAP's binary
files are read and written byte for byte (a read -> write cycle gives the same bytes); a
malformed one raises `ValueError` naming the file and the byte offset (`cameras.bin:12: ...`).

Frames follow jaxframes' naming: `T_world_body` maps body (camera, IMU) coordinates to the
world frame; COLMAP stores world-to-camera poses (`T_cam_world`, see
`convert.from_colmap_qvec_tvec`). A `PoseGraph` holds vertex poses `T_world_vertex`, edge
measurements `T_i_j` and information matrices in jaxframes' tangent order `(v, omega)`, or
`(v_x, v_y, theta)` for a planar graph.
"""

from __future__ import annotations

import bz2
import dataclasses
import math
import os
import struct
from collections.abc import Iterable, Iterator, Sequence
from typing import Literal, TextIO, cast, overload

import numpy as np

from . import _host

__all__ = [
    "BALProblem",
    "ColmapCamera",
    "ColmapFrame",
    "ColmapImage",
    "ColmapModel",
    "ColmapPoint3D",
    "ColmapRig",
    "ColmapRigSensor",
    "PoseGraph",
    "read_bal",
    "read_colmap_cameras",
    "read_colmap_cameras_binary",
    "read_colmap_frames",
    "read_colmap_frames_binary",
    "read_colmap_images",
    "read_colmap_images_binary",
    "read_colmap_model",
    "read_colmap_points3D",
    "read_colmap_points3D_binary",
    "read_colmap_rigs",
    "read_colmap_rigs_binary",
    "read_euroc",
    "read_g2o",
    "read_kitti",
    "read_toro2d",
    "read_toro3d",
    "read_tum",
    "write_bal",
    "write_colmap_cameras",
    "write_colmap_cameras_binary",
    "write_colmap_frames",
    "write_colmap_frames_binary",
    "write_colmap_images",
    "write_colmap_images_binary",
    "write_colmap_model",
    "write_colmap_points3D",
    "write_colmap_points3D_binary",
    "write_colmap_rigs",
    "write_colmap_rigs_binary",
    "write_euroc",
    "write_g2o",
    "write_kitti",
    "write_toro2d",
    "write_toro3d",
    "write_tum",
]


def _where(path: str | os.PathLike, number: int) -> str:
    return f"{os.fspath(path)}:{number}"


def _open_text(path: str | os.PathLike, mode: Literal["r", "w"]) -> TextIO:
    """The UTF-8 text file `path` opened for "r" or "w", through bzip2 if it ends in `.bz2`."""
    if os.fspath(path).endswith(".bz2"):
        return cast(TextIO, bz2.open(path, mode + "t", encoding="utf-8"))
    return open(path, mode, encoding="utf-8")


def _lines(path: str | os.PathLike, *, keep_blank: bool = False) -> Iterator[tuple[int, str]]:
    """The data lines of a text file (stripped) with their 1-based numbers; comments skipped.
    A name ending in `.bz2` is read through bzip2."""
    with _open_text(path, "r") as f:
        for number, line in enumerate(f, start=1):
            text = line.strip()
            if text.startswith("#") or (not text and not keep_blank):
                continue
            yield number, text


def _numbers(path, number: int, fields: list[str], what: str = "") -> list[float]:
    """Fields as finite floats, or a `ValueError` naming the file, line and field."""
    try:  # the common case in one pass; a bad line is read again field by field
        values = [float(field) for field in fields]
    except ValueError:
        values = []
    if len(values) == len(fields) and all(map(math.isfinite, values)):
        return values
    values = []
    for field in fields:
        try:
            value = float(field)
        except ValueError:
            raise ValueError(f"{_where(path, number)}: {what}not a number: {field!r}") from None
        if not np.isfinite(value):
            raise ValueError(f"{_where(path, number)}: {what}non-finite number {field!r}")
        values.append(value)
    return values


def _integer(path, number: int, field: str, what: str) -> int:
    try:
        return int(field)
    except ValueError:
        raise ValueError(
            f"{_where(path, number)}: {what} must be an integer, got {field!r}"
        ) from None


def _table(path, width: int, *, delimiter: str | None = None, at_least: bool = False):
    """The rows of a table of numbers as float64 (N, width) plus the line numbers."""
    rows, numbers = [], []
    for number, text in _lines(path):
        fields = [f.strip() for f in text.split(delimiter)]
        if len(fields) != width and not (at_least and len(fields) >= width):
            expected = f"at least {width}" if at_least else f"{width}"
            raise ValueError(
                f"{_where(path, number)}: expected {expected} numbers, got {len(fields)}: "
                f"{text[:80]!r}"
            )
        if rows and len(fields) != len(rows[0]):
            raise ValueError(
                f"{_where(path, number)}: {len(fields)} numbers, but line {numbers[0]} has "
                f"{len(rows[0])}"
            )
        rows.append(fields)
        numbers.append(number)
    return rows, numbers


def _check_quaternions(path, q_wxyz: np.ndarray, numbers: list[int]) -> None:
    bad = np.all(q_wxyz == 0, axis=-1)
    if np.any(bad):
        line = numbers[int(np.argmax(bad))]
        raise ValueError(f"{_where(path, line)}: the quaternion has norm 0")


def _frames_from(position: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4, 4) float64 frames; the rotation of each quaternion after normalisation."""
    return _host.assemble(_host.quaternion_to_matrix(q_wxyz), position)


def _pose_columns(name: str, T, quaternions_wxyz, n: int):
    """`(positions, quaternions_wxyz)` of (n, 4, 4) rigid frames or of given (n, 3) + (n, 4)."""
    T = np.asarray(T, dtype=np.float64)
    if quaternions_wxyz is None:
        if T.shape != (n, 4, 4):
            raise ValueError(
                f"{name} must have shape ({n}, 4, 4) to match {n} timestamps, got {T.shape}"
            )
        return T[:, :3, 3], _host.matrix_to_quaternion(T[:, :3, :3])
    q = np.asarray(quaternions_wxyz, dtype=np.float64)
    if T.shape != (n, 3) or q.shape != (n, 4):
        raise ValueError(
            f"with quaternions_wxyz, {name} must be ({n}, 3) positions and quaternions_wxyz "
            f"({n}, 4) to match {n} timestamps, got {T.shape} and {q.shape}"
        )
    return T, q


def _write_rows(path, header: str, rows: Iterable[Iterable], delimiter: str = " ") -> None:
    with open(path, "w", encoding="utf-8") as f:
        if header:
            f.write(header + "\n")
        for row in rows:
            f.write(delimiter.join(_text(x) for x in row) + "\n")


def _text(x) -> str:
    """`repr` of a float (round-trips exactly), decimal digits of an integer, a string as is."""
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return repr(float(x))


def _timestamps(name: str, timestamps, n: int | None = None, integer: bool = False):
    t = np.asarray(timestamps)
    if t.ndim != 1 or (n is not None and len(t) != n):
        expected = f"({n},)" if n is not None else "(N,)"
        raise ValueError(f"{name} must have shape {expected}, got {t.shape}")
    if integer:
        if not np.issubdtype(t.dtype, np.integer):
            raise TypeError(f"{name} must be integers (nanoseconds), got dtype {t.dtype}")
        return t.astype(np.int64)
    return t.astype(np.float64)


# --- TUM RGB-D: `timestamp tx ty tz qx qy qz qw` (Sturm et al. 2012) ---------------------------


@overload
def read_tum(
    path: str | os.PathLike, *, frames: Literal[True] = True
) -> tuple[np.ndarray, np.ndarray]: ...
@overload
def read_tum(
    path: str | os.PathLike, *, frames: Literal[False]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
@overload
def read_tum(path: str | os.PathLike, *, frames: bool) -> tuple[np.ndarray, ...]: ...
def read_tum(path: str | os.PathLike, *, frames: bool = True) -> tuple[np.ndarray, ...]:
    """Reads a TUM RGB-D trajectory: `timestamp tx ty tz qx qy qz qw` per line.

    Args:
      path: the file.
      frames: return 4x4 frames (default), or the file's own numbers.

    Returns:
      `(timestamps, T_world_body)`: (N,) seconds and (N, 4, 4) float64 frames (the TUM pose
      maps the body, e.g. camera, frame to the world frame), quaternions normalised; or, with
      `frames=False`, `(timestamps, positions, quaternions_wxyz)` exactly as written, which
      `write_tum` writes back byte for byte (a matrix holds the rotation, not the file's
      quaternion bits).

    Raises:
      ValueError: naming the file and line for a line without 8 numbers, a non-number or
        non-finite number, or a quaternion of zero norm.
    """
    rows, numbers = _table(path, 8)
    data = np.asarray(
        [_numbers(path, n, row) for n, row in zip(numbers, rows)], dtype=np.float64
    ).reshape(-1, 8)
    q_wxyz = data[:, [7, 4, 5, 6]]
    _check_quaternions(path, q_wxyz, numbers)
    if not frames:
        return data[:, 0], data[:, 1:4], q_wxyz
    return data[:, 0], _frames_from(data[:, 1:4], q_wxyz)


def write_tum(path: str | os.PathLike, timestamps, T_world_body, quaternions_wxyz=None) -> None:
    """Writes a TUM trajectory (`timestamp tx ty tz qx qy qz qw`), floats in `repr` precision.

    Args:
      path: the file (overwritten).
      timestamps: (N,) seconds.
      T_world_body: (N, 4, 4) rigid frames (quaternions written with `w >= 0`), or (N, 3)
        positions when `quaternions_wxyz` is given.
      quaternions_wxyz: optional (N, 4) quaternions, written as given (see `read_tum`).
    """
    t = _timestamps("timestamps", timestamps)
    position, q = _pose_columns("T_world_body", T_world_body, quaternions_wxyz, len(t))
    rows = np.concatenate([t[:, None], position, q[:, 1:], q[:, :1]], axis=-1)
    _write_rows(path, "# timestamp tx ty tz qx qy qz qw", rows)


# --- KITTI odometry: the first three rows of T_world_cam, row-major, 12 numbers per line -------


def read_kitti(path: str | os.PathLike):
    """Reads a KITTI odometry pose file: 12 numbers per line, the rows of a 3x4 `[R | t]`.

    Pose `i` maps the coordinates of camera `i` to those of camera 0 (KITTI's world). The
    matrices are returned as written, not re-orthonormalised, so a round trip is exact. The
    file has no timestamps (KITTI keeps them in `times.txt`, one number per line).

    Returns:
      (N, 4, 4) float64 frames `T_world_cam`.

    Raises:
      ValueError: naming the file and line for a line without 12 numbers or a non-number.
    """
    rows, numbers = _table(path, 12)
    data = np.asarray(
        [_numbers(path, n, row) for n, row in zip(numbers, rows)], dtype=np.float64
    ).reshape(-1, 3, 4)
    bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (len(data), 1, 4))
    return np.concatenate([data, bottom], axis=-2)


def write_kitti(path: str | os.PathLike, T_world_cam) -> None:
    """Writes (N, 4, 4) frames as a KITTI pose file (the top 3x4 block, row-major, `repr`)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_world_cam must have shape (N, 4, 4), got {T.shape}")
    _write_rows(path, "", T[:, :3, :].reshape(-1, 12))


# --- EuRoC MAV ground truth: `timestamp [ns], p x y z, q w x y z[, more columns]` -------------

_EUROC_POSE = "p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"
# The nine further columns of `state_groundtruth_estimate0/data.csv` (Burri et al. 2016).
_EUROC_STATE = (
    "v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],"
    "b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],"
    "b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]"
)


@overload
def read_euroc(
    path: str | os.PathLike, *, frames: Literal[True] = True
) -> tuple[np.ndarray, np.ndarray]: ...
@overload
def read_euroc(
    path: str | os.PathLike, *, frames: Literal[False]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
@overload
def read_euroc(path: str | os.PathLike, *, frames: bool) -> tuple[np.ndarray, ...]: ...
def read_euroc(path: str | os.PathLike, *, frames: bool = True) -> tuple[np.ndarray, ...]:
    """Reads an EuRoC MAV ground-truth CSV (`#timestamp, p_RS_R_x, ..., q_RS_w, q_RS_x, ...`).

    Columns: the timestamp in integer nanoseconds, the position, the quaternion `w x y z` of
    the body (IMU) frame in the world frame, then any further columns (the state file adds
    velocity and gyroscope and accelerometer biases). Timestamps stay int64: nanoseconds since
    the epoch exceed float64's 53-bit integers, so a float would round them.

    Args:
      path: the file (`mav0/state_groundtruth_estimate0/data.csv` or one written by
        `write_euroc`).
      frames: return 4x4 frames (default), or the file's own numbers.

    Returns:
      `(timestamps_ns, T_world_body)`: (N,) int64 and (N, 4, 4) float64 frames; or, with
      `frames=False`, `(timestamps_ns, positions, quaternions_wxyz, extra)` exactly as written,
      `extra` being the (N, K) further columns (K may be 0).

    Raises:
      ValueError: naming the file and line for fewer than 8 columns, rows of different
        lengths, a non-integer timestamp, a non-number, or a quaternion of zero norm.
    """
    rows, numbers = _table(path, 8, delimiter=",", at_least=True)
    t = np.asarray(
        [_integer(path, n, row[0], "the timestamp") for n, row in zip(numbers, rows)],
        dtype=np.int64,
    )
    width = len(rows[0]) if rows else 8
    data = np.asarray(
        [_numbers(path, n, row[1:]) for n, row in zip(numbers, rows)], dtype=np.float64
    ).reshape(-1, width - 1)
    _check_quaternions(path, data[:, 3:7], numbers)
    if not frames:
        return t, data[:, :3], data[:, 3:7], data[:, 7:]
    return t, _frames_from(data[:, :3], data[:, 3:7])


def write_euroc(
    path: str | os.PathLike, timestamps_ns, T_world_body, quaternions_wxyz=None, extra=None
) -> None:
    """Writes an EuRoC ground-truth CSV, floats in `repr` precision.

    Args:
      path: the file (overwritten).
      timestamps_ns: (N,) integer nanoseconds.
      T_world_body: (N, 4, 4) rigid frames (quaternions written with `w >= 0`), or (N, 3)
        positions when `quaternions_wxyz` is given.
      quaternions_wxyz: optional (N, 4) quaternions `w x y z`, written as given.
      extra: optional (N, K) further columns (velocity and biases when K = 9, named as in
        EuRoC's state file; `extra_0`, ... otherwise).
    """
    t = _timestamps("timestamps_ns", timestamps_ns, integer=True)
    position, q = _pose_columns("T_world_body", T_world_body, quaternions_wxyz, len(t))
    extra = np.zeros((len(t), 0)) if extra is None else np.asarray(extra, dtype=np.float64)
    if extra.ndim != 2 or len(extra) != len(t):
        raise ValueError(f"extra must have shape ({len(t)}, K), got {extra.shape}")
    header = "#timestamp [ns]," + _EUROC_POSE
    if extra.shape[1] == 9:
        header += "," + _EUROC_STATE
    elif extra.shape[1]:
        header += "," + ",".join(f"extra_{k}" for k in range(extra.shape[1]))
    values = np.concatenate([position, q, extra], axis=-1)
    _write_rows(path, header, ([int(s), *v] for s, v in zip(t, values)), delimiter=",")


# --- COLMAP models: cameras, images, points3D, rigs and frames, as text (`*.txt`) and binary
# (`*.bin`) files (Schönberger & Frahm 2016; `colmap/scene/reconstruction_io_{text,binary}.cc`)

# COLMAP's camera models: (model id, name, parameters in COLMAP's order), as
# `colmap/sensor/models.h` defines them (the id is the one in `cameras.bin`, the parameters its
# `params_info` strings; the tests compare the table with pycolmap 4.2's `CameraModelId` and
# `Camera.params_info`). The one table of them: `convert.from_colmap_camera` reads the
# parameters by name.
_COLMAP_MODELS = (
    (0, "SIMPLE_PINHOLE", "f, cx, cy"),
    (1, "PINHOLE", "fx, fy, cx, cy"),
    (2, "SIMPLE_RADIAL", "f, cx, cy, k"),
    (3, "RADIAL", "f, cx, cy, k1, k2"),
    (4, "OPENCV", "fx, fy, cx, cy, k1, k2, p1, p2"),
    (5, "OPENCV_FISHEYE", "fx, fy, cx, cy, k1, k2, k3, k4"),
    (6, "FULL_OPENCV", "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6"),
    (7, "FOV", "fx, fy, cx, cy, omega"),
    (8, "SIMPLE_RADIAL_FISHEYE", "f, cx, cy, k"),
    (9, "RADIAL_FISHEYE", "f, cx, cy, k1, k2"),
    (10, "THIN_PRISM_FISHEYE", "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, sx1, sy1"),
    (
        11,
        "RAD_TAN_THIN_PRISM_FISHEYE",
        "fx, fy, cx, cy, k0, k1, k2, k3, k4, k5, p0, p1, s0, s1, s2, s3",
    ),
    (12, "SIMPLE_DIVISION", "f, cx, cy, k"),
    (13, "DIVISION", "fx, fy, cx, cy, k"),
    (14, "SIMPLE_FISHEYE", "f, cx, cy"),
    (15, "FISHEYE", "fx, fy, cx, cy"),
    (16, "EUCM", "fx, fy, cx, cy, alpha, beta"),
    (17, "EQUIRECTANGULAR", "w, h"),
)
_COLMAP_MODEL_PARAMS = {name: tuple(params.split(", ")) for _, name, params in _COLMAP_MODELS}
_COLMAP_MODEL_IDS = {name: model_id for model_id, name, _ in _COLMAP_MODELS}
_COLMAP_MODEL_NAMES = {model_id: name for model_id, name, _ in _COLMAP_MODELS}
# COLMAP's `SensorType` (`colmap/sensor/rig.h`): its name in text files, its int32 in binary ones.
_COLMAP_SENSOR_TYPES = {"INVALID": -1, "CAMERA": 0, "IMU": 1}
_COLMAP_SENSOR_NAMES = {number: name for name, number in _COLMAP_SENSOR_TYPES.items()}

# The records of COLMAP's binary files, little endian and packed, with COLMAP's id types
# (`camera_t`, `image_t`, `rig_t`, `frame_t`, `point2D_t`: uint32; `point3D_t`: uint64; a
# model id or sensor type: int32). Each file opens with its uint64 number of records.
_U8, _U64 = struct.Struct("<B"), struct.Struct("<Q")
_CAMERA_BIN = struct.Struct("<IiQQ")  # camera_id, model_id, width, height; then the params
_IMAGE_BIN = struct.Struct("<I7dI")  # image_id, qw qx qy qz tx ty tz, camera_id; then the name
_POINT2D_BIN = np.dtype([("xy", "<f8", (2,)), ("point3D_id", "<i8")])  # uint64 max is -1
_POINT3D_BIN = np.dtype(
    [
        ("point3D_id", "<u8"),
        ("xyz", "<f8", (3,)),
        ("rgb", "u1", (3,)),
        ("error", "<f8"),
        ("track_length", "<u8"),
    ]
)
_TRACK_BIN = np.dtype([("image_id", "<u4"), ("point2D_idx", "<u4")])
_RIG_BIN = struct.Struct("<II")  # rig_id, num_sensors
_SENSOR_BIN = struct.Struct("<iI")  # sensor type, sensor id
_POSE_BIN = struct.Struct("<7d")  # qw qx qy qz tx ty tz
_FRAME_BIN = struct.Struct("<II7dI")  # frame_id, rig_id, rig_from_world, num_data_ids
_DATA_ID_BIN = struct.Struct("<iIQ")  # sensor type, sensor id, data id


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapCamera:
    """One camera of COLMAP's `cameras.txt` (`CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`) or
    `cameras.bin`.

    Attributes:
      camera_id: COLMAP's id.
      model: the model name (`PINHOLE`, `OPENCV`, ...).
      width, height: the image size in pixels.
      params: (P,) float64 model parameters in COLMAP's order, with COLMAP's pixel convention
        (the centre of the top-left pixel is (0.5, 0.5); `convert.from_colmap_camera` gives
        OpenCV's `K`).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapImage:
    """One image of COLMAP's `images.txt` (a two-line record) or `images.bin`.

    Attributes:
      image_id: COLMAP's id.
      qvec: (4,) world-to-camera rotation, quaternion wxyz (`convert.from_colmap_qvec_tvec`
        builds `T_cam_world`).
      tvec: (3,) world-to-camera translation.
      camera_id: the camera's id in `cameras.txt`.
      name: the image file name.
      xys: (M, 2) float64 keypoint pixels (COLMAP's pixel convention).
      point3D_ids: (M,) int64 ids of the observed 3D points, -1 where none.
    """

    image_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str
    xys: np.ndarray
    point3D_ids: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapPoint3D:
    """One 3D point of COLMAP's `points3D.txt`
    (`POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)`) or `points3D.bin`.

    Attributes:
      point3D_id: COLMAP's id.
      xyz: (3,) float64 world position.
      rgb: (3,) int64 colour, 0-255.
      error: the mean reprojection error COLMAP stored, in pixels.
      image_ids: (L,) int64 the images that observe the point.
      point2D_idxs: (L,) int64 the keypoint of each observation in its image's `xys`.
    """

    point3D_id: int
    xyz: np.ndarray
    rgb: np.ndarray
    error: float
    image_ids: np.ndarray
    point2D_idxs: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapRigSensor:
    """A sensor of a COLMAP rig other than its reference sensor.

    Attributes:
      sensor_type: `"CAMERA"` or `"IMU"` (COLMAP's `SensorType`).
      sensor_id: the sensor's id (for a camera, its `camera_id`).
      qvec: (4,) float64 rotation of `sensor_from_rig` (`T_sensor_rig`, rig to sensor), wxyz,
        or None where the rig's calibration does not know the pose.
      tvec: (3,) float64 translation of `sensor_from_rig`, or None with `qvec`.
    """

    sensor_type: str
    sensor_id: int
    qvec: np.ndarray | None
    tvec: np.ndarray | None


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapRig:
    """One rig of COLMAP's `rigs.txt` / `rigs.bin` (COLMAP 3.12 and later).

    Attributes:
      rig_id: COLMAP's id.
      ref_sensor: `(sensor_type, sensor_id)` of the reference sensor, whose frame is the rig's
        (its `sensor_from_rig` is the identity); None for a rig without sensors.
      sensors: the other sensors, each with its `sensor_from_rig` pose, in file order.
    """

    rig_id: int
    ref_sensor: tuple[str, int] | None
    sensors: tuple[ColmapRigSensor, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapFrame:
    """One frame of COLMAP's `frames.txt` / `frames.bin` (COLMAP 3.12 and later): the
    measurements its rig's sensors took at one time.

    Attributes:
      frame_id: COLMAP's id.
      rig_id: the rig's id in `rigs.txt`.
      qvec: (4,) float64 rotation of `rig_from_world` (`T_rig_world`, world to rig), wxyz.
      tvec: (3,) float64 translation of `rig_from_world`.
      data_ids: `(sensor_type, sensor_id, data_id)` of each measurement in file order; for a
        camera, `data_id` is the `image_id`.
    """

    frame_id: int
    rig_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    data_ids: tuple[tuple[str, int, int], ...]


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapModel:
    """A COLMAP model directory (`read_colmap_model`): each part as `{id: record}` in file
    order.

    Attributes:
      cameras, images, points3D: `read_colmap_cameras`, `read_colmap_images` and
        `read_colmap_points3D` (or their `_binary` twins) of its files.
      rigs, frames: those of `rigs.*` and `frames.*` (COLMAP 3.12 and later), or None where
        the directory has none.
    """

    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points3D: dict[int, ColmapPoint3D]
    rigs: dict[int, ColmapRig] | None = None
    frames: dict[int, ColmapFrame] | None = None


def _records(records) -> list:
    """The records of a dict from a reader, or of an iterable, as a list."""
    return list(records.values() if isinstance(records, dict) else records)


def _insert(records: dict, key: int, record, where: str, field: str) -> None:
    if key in records:
        raise ValueError(f"{where}: {field} {key} appears twice")
    records[key] = record


def _check_params(where: str, model: str, count: int) -> None:
    names = _COLMAP_MODEL_PARAMS.get(model)
    if names is not None and count != len(names):
        raise ValueError(
            f"{where}: camera model {model} has {len(names)} parameters ({', '.join(names)}), "
            f"got {count}"
        )


def _check_finite(path, values: np.ndarray, numbers: Sequence[int]) -> None:
    """A `ValueError` naming the file and the number (a byte offset) of the first of the
    (N, K) rows that holds a NaN or an infinity."""
    bad = ~np.all(np.isfinite(values), axis=-1)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(f"{_where(path, numbers[k])}: non-finite number in {values[k].tolist()}")


def _keypoints(image: ColmapImage) -> tuple[np.ndarray, np.ndarray]:
    """`(xys, point3D_ids)` of an image as (M, 2) float64 and (M,) int64."""
    xys = np.asarray(image.xys, dtype=np.float64).reshape(-1, 2)
    ids = np.asarray(image.point3D_ids, dtype=np.int64).reshape(-1)
    if len(xys) != len(ids):
        raise ValueError(
            f"image {image.image_id}: xys {xys.shape} and point3D_ids {ids.shape} must have the "
            "same length"
        )
    return xys, ids


def _track(point: ColmapPoint3D) -> tuple[np.ndarray, np.ndarray]:
    """`(image_ids, point2D_idxs)` of a 3D point as two (L,) int64."""
    image_ids = np.asarray(point.image_ids, dtype=np.int64).reshape(-1)
    idxs = np.asarray(point.point2D_idxs, dtype=np.int64).reshape(-1)
    if len(image_ids) != len(idxs):
        raise ValueError(
            f"point {point.point3D_id}: image_ids {image_ids.shape} and point2D_idxs "
            f"{idxs.shape} must have the same length"
        )
    return image_ids, idxs


def _pose(qvec, tvec) -> list[float]:
    return [*np.asarray(qvec, np.float64).reshape(4), *np.asarray(tvec, np.float64).reshape(3)]


# --- COLMAP text files


def read_colmap_cameras(path: str | os.PathLike) -> dict[int, ColmapCamera]:
    """Reads COLMAP's `cameras.txt` into `{camera_id: ColmapCamera}` (in file order).

    Raises:
      ValueError: naming the file and line for a short line, a non-integer id or size, a
        non-number parameter, a known model with the wrong number of parameters, or a repeated
        camera id.
    """
    cameras: dict[int, ColmapCamera] = {}
    for number, text in _lines(path):
        fields = text.split()
        if len(fields) < 4:
            raise ValueError(
                f"{_where(path, number)}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got "
                f"{text[:80]!r}"
            )
        camera_id = _integer(path, number, fields[0], "CAMERA_ID")
        model = fields[1]
        width = _integer(path, number, fields[2], "WIDTH")
        height = _integer(path, number, fields[3], "HEIGHT")
        params = _numbers(path, number, fields[4:], "PARAMS: ")
        _check_params(_where(path, number), model, len(params))
        camera = ColmapCamera(camera_id, model, width, height, np.asarray(params, np.float64))
        _insert(cameras, camera_id, camera, _where(path, number), "CAMERA_ID")
    return cameras


def write_colmap_cameras(path: str | os.PathLike, cameras) -> None:
    """Writes `ColmapCamera`s (a dict from `read_colmap_cameras` or an iterable) as
    `cameras.txt`, with COLMAP's header, floats in `repr` precision."""
    cameras = _records(cameras)
    header = (
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(cameras)}"
    )
    _write_rows(
        path,
        header,
        (
            [c.camera_id, c.model, c.width, c.height, *np.asarray(c.params, dtype=np.float64)]
            for c in cameras
        ),
    )


def read_colmap_images(path: str | os.PathLike) -> dict[int, ColmapImage]:
    """Reads COLMAP's `images.txt` into `{image_id: ColmapImage}` (in file order).

    Each image has two lines: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then its
    keypoints as `X Y POINT3D_ID` triples; the second line is empty for an image without
    keypoints, so blank lines are data here. The name is the rest of the first line.

    Raises:
      ValueError: naming the file and line for a short pose line, a non-number, a keypoint
        line whose length is not a multiple of 3, a non-integer id, a missing keypoint line,
        a zero quaternion or a repeated image id.
    """
    images: dict[int, ColmapImage] = {}
    lines = _lines(path, keep_blank=True)
    for number, text in lines:
        if not text and not images:
            continue  # blank lines before the first record
        fields = text.split(maxsplit=9)
        if len(fields) < 10:
            raise ValueError(
                f"{_where(path, number)}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID "
                f"NAME, got {text[:80]!r}"
            )
        image_id = _integer(path, number, fields[0], "IMAGE_ID")
        pose = np.asarray(_numbers(path, number, fields[1:8]), dtype=np.float64)
        _check_quaternions(path, pose[None, :4], [number])
        camera_id = _integer(path, number, fields[8], "CAMERA_ID")
        second = next(lines, None)
        if second is None:
            raise ValueError(
                f"{_where(path, number)}: image {image_id} has no keypoint line (POINTS2D[], "
                "possibly empty) after it"
            )
        point_number, point_text = second
        points = point_text.split()
        if len(points) % 3:
            raise ValueError(
                f"{_where(path, point_number)}: POINTS2D[] must be X Y POINT3D_ID triples, got "
                f"{len(points)} fields"
            )
        xys = _numbers(path, point_number, points[0::3] + points[1::3], "POINTS2D: ")
        m = len(points) // 3
        ids = [_integer(path, point_number, f, "POINT3D_ID") for f in points[2::3]]
        image = ColmapImage(
            image_id=image_id,
            qvec=pose[:4],
            tvec=pose[4:],
            camera_id=camera_id,
            name=fields[9],
            xys=np.asarray(xys, dtype=np.float64).reshape(2, m).T.copy(),
            point3D_ids=np.asarray(ids, dtype=np.int64),
        )
        _insert(images, image_id, image, _where(path, number), "IMAGE_ID")
    return images


def write_colmap_images(path: str | os.PathLike, images) -> None:
    """Writes `ColmapImage`s (a dict from `read_colmap_images` or an iterable) as `images.txt`,
    with COLMAP's header, floats in `repr` precision."""
    images = _records(images)
    keypoints = [_keypoints(image) for image in images]
    observations = sum(len(ids) for _, ids in keypoints)
    mean = observations / len(images) if images else 0.0
    with open(path, "w", encoding="utf-8") as f:
        f.write(
            "# Image list with two lines of data per image:\n"
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
            "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
            f"# Number of images: {len(images)}, mean observations per image: {mean!r}\n"
        )
        for image, (xys, ids) in zip(images, keypoints):
            pose = _pose(image.qvec, image.tvec)
            f.write(" ".join(_text(x) for x in [image.image_id, *pose, image.camera_id]))
            f.write(f" {image.name}\n")
            f.write(" ".join(f"{x!r} {y!r} {i}" for (x, y), i in zip(xys.tolist(), ids)) + "\n")


def read_colmap_points3D(path: str | os.PathLike) -> dict[int, ColmapPoint3D]:
    """Reads COLMAP's `points3D.txt` into `{point3D_id: ColmapPoint3D}` (in file order).

    Raises:
      ValueError: naming the file and line for a short line, a non-number, a non-integer id,
        colour or track entry, a colour outside 0-255, a track whose length is odd, or a
        repeated point id.
    """
    points: dict[int, ColmapPoint3D] = {}
    for number, text in _lines(path):
        fields = text.split()
        if len(fields) < 8:
            raise ValueError(
                f"{_where(path, number)}: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got "
                f"{text[:80]!r}"
            )
        point3D_id = _integer(path, number, fields[0], "POINT3D_ID")
        xyz = _numbers(path, number, fields[1:4], "X Y Z: ")
        rgb = [_integer(path, number, f, "R G B") for f in fields[4:7]]
        if not all(0 <= c <= 255 for c in rgb):
            raise ValueError(f"{_where(path, number)}: R G B must be in 0-255, got {rgb}")
        (error,) = _numbers(path, number, fields[7:8], "ERROR: ")
        track = fields[8:]
        if len(track) % 2:
            raise ValueError(
                f"{_where(path, number)}: TRACK[] must be IMAGE_ID POINT2D_IDX pairs, got "
                f"{len(track)} fields"
            )
        track_ids = [_integer(path, number, f, "TRACK[]") for f in track]
        point = ColmapPoint3D(
            point3D_id=point3D_id,
            xyz=np.asarray(xyz, dtype=np.float64),
            rgb=np.asarray(rgb, dtype=np.int64),
            error=error,
            image_ids=np.asarray(track_ids[0::2], dtype=np.int64),
            point2D_idxs=np.asarray(track_ids[1::2], dtype=np.int64),
        )
        _insert(points, point3D_id, point, _where(path, number), "POINT3D_ID")
    return points


def write_colmap_points3D(path: str | os.PathLike, points) -> None:
    """Writes `ColmapPoint3D`s (a dict from `read_colmap_points3D` or an iterable) as
    `points3D.txt`, with COLMAP's header, floats in `repr` precision."""
    rows = []
    for p in _records(points):
        track = np.stack(_track(p), axis=1).reshape(-1).tolist()
        xyz = np.asarray(p.xyz, dtype=np.float64).tolist()
        rgb = np.asarray(p.rgb, dtype=np.int64).tolist()
        rows.append([p.point3D_id, *xyz, *rgb, float(p.error), *track])
    mean = sum(len(r) - 8 for r in rows) / 2 / len(rows) if rows else 0.0
    header = (
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        f"# Number of points: {len(rows)}, mean track length: {mean!r}"
    )
    _write_rows(path, header, rows)


class _Fields:
    """The fields of one line of `rigs.txt` or `frames.txt`, taken from the front; errors name
    the file and line."""

    def __init__(self, path, number: int, text: str):
        self.where = _where(path, number)
        self.path, self.number, self.fields, self.next = path, number, text.split(), 0

    def take(self, count: int, what: str) -> list[str]:
        if self.next + count > len(self.fields):
            raise ValueError(f"{self.where}: the line ends before {what}")
        self.next += count
        return self.fields[self.next - count : self.next]

    def integer(self, what: str) -> int:
        return _integer(self.path, self.number, self.take(1, what)[0], what)

    def sensor(self, what: str) -> tuple[str, int]:
        (name,) = self.take(1, f"{what}_TYPE")
        if name not in _COLMAP_SENSOR_TYPES:
            raise ValueError(
                f"{self.where}: {what}_TYPE must be one of {', '.join(_COLMAP_SENSOR_TYPES)}, "
                f"got {name!r}"
            )
        return name, self.integer(f"{what}_ID")

    def pose(self, what: str) -> tuple[np.ndarray, np.ndarray]:
        fields = self.take(7, f"{what}[QW, QX, QY, QZ, TX, TY, TZ]")
        pose = np.asarray(_numbers(self.path, self.number, fields), dtype=np.float64)
        _check_quaternions(self.path, pose[None, :4], [self.number])
        return pose[:4], pose[4:]

    def end(self) -> None:
        if self.next != len(self.fields):
            raise ValueError(
                f"{self.where}: {len(self.fields) - self.next} fields after the end of the "
                f"record: {' '.join(self.fields[self.next :])[:80]!r}"
            )


def read_colmap_rigs(path: str | os.PathLike) -> dict[int, ColmapRig]:
    """Reads COLMAP's `rigs.txt` into `{rig_id: ColmapRig}` (in file order).

    A line is `RIG_ID NUM_SENSORS REF_SENSOR_TYPE REF_SENSOR_ID`, then for each other sensor
    `SENSOR_TYPE SENSOR_ID HAS_POSE` and, where `HAS_POSE` is 1, `sensor_from_rig` as
    `QW QX QY QZ TX TY TZ`.

    Raises:
      ValueError: naming the file and line for a short or long line, a non-integer, a
        non-number, an unknown sensor type, `HAS_POSE` other than 0 or 1, a zero quaternion or
        a repeated rig id.
    """
    rigs: dict[int, ColmapRig] = {}
    for number, text in _lines(path):
        fields = _Fields(path, number, text)
        rig_id = fields.integer("RIG_ID")
        count = fields.integer("NUM_SENSORS")
        ref_sensor = fields.sensor("REF_SENSOR") if count > 0 else None
        sensors = []
        for _ in range(count - 1):
            sensor_type, sensor_id = fields.sensor("SENSOR")
            has_pose = fields.integer("HAS_POSE")
            if has_pose not in (0, 1):
                raise ValueError(f"{fields.where}: HAS_POSE must be 0 or 1, got {has_pose}")
            qvec, tvec = fields.pose("SENSOR_FROM_RIG") if has_pose else (None, None)
            sensors.append(ColmapRigSensor(sensor_type, sensor_id, qvec, tvec))
        fields.end()
        _insert(rigs, rig_id, ColmapRig(rig_id, ref_sensor, tuple(sensors)), fields.where, "RIG_ID")
    return rigs


def _sensor_from_rig(sensor: ColmapRigSensor) -> list[float] | None:
    """The 7 numbers of a sensor's pose, or None for a sensor without one."""
    if (sensor.qvec is None) != (sensor.tvec is None):
        raise ValueError(
            f"sensor {sensor.sensor_type} {sensor.sensor_id}: qvec and tvec must both be given "
            "or both be None"
        )
    return None if sensor.qvec is None else _pose(sensor.qvec, sensor.tvec)


def write_colmap_rigs(path: str | os.PathLike, rigs) -> None:
    """Writes `ColmapRig`s (a dict from `read_colmap_rigs` or an iterable) as `rigs.txt`, with
    COLMAP's header, floats in `repr` precision."""
    rigs = _records(rigs)
    header = (
        "# Rig calib list with one line of data per calib:\n"
        "#   RIG_ID, NUM_SENSORS, REF_SENSOR_TYPE, REF_SENSOR_ID, SENSORS[] as (SENSOR_TYPE, "
        "SENSOR_ID, HAS_POSE, [QW, QX, QY, QZ, TX, TY, TZ])\n"
        f"# Number of rigs: {len(rigs)}"
    )
    rows = []
    for rig in rigs:
        if rig.ref_sensor is None and rig.sensors:
            raise ValueError(f"rig {rig.rig_id}: a rig with sensors needs a ref_sensor")
        row = [rig.rig_id, len(rig.sensors) + (rig.ref_sensor is not None)]
        row += [] if rig.ref_sensor is None else list(rig.ref_sensor)
        for sensor in rig.sensors:
            pose = _sensor_from_rig(sensor)
            row += [sensor.sensor_type, sensor.sensor_id, *([0] if pose is None else [1, *pose])]
        rows.append(row)
    _write_rows(path, header, rows)


def read_colmap_frames(path: str | os.PathLike) -> dict[int, ColmapFrame]:
    """Reads COLMAP's `frames.txt` into `{frame_id: ColmapFrame}` (in file order).

    A line is `FRAME_ID RIG_ID QW QX QY QZ TX TY TZ NUM_DATA_IDS`, the pose `rig_from_world`,
    then `SENSOR_TYPE SENSOR_ID DATA_ID` for each data id.

    Raises:
      ValueError: naming the file and line for a short or long line, a non-integer, a
        non-number, an unknown sensor type, a zero quaternion or a repeated frame id.
    """
    frames: dict[int, ColmapFrame] = {}
    for number, text in _lines(path):
        fields = _Fields(path, number, text)
        frame_id = fields.integer("FRAME_ID")
        rig_id = fields.integer("RIG_ID")
        qvec, tvec = fields.pose("RIG_FROM_WORLD")
        count = fields.integer("NUM_DATA_IDS")
        data_ids = tuple(
            (*fields.sensor("SENSOR"), fields.integer("DATA_ID")) for _ in range(count)
        )
        fields.end()
        frame = ColmapFrame(frame_id, rig_id, qvec, tvec, data_ids)
        _insert(frames, frame_id, frame, fields.where, "FRAME_ID")
    return frames


def write_colmap_frames(path: str | os.PathLike, frames) -> None:
    """Writes `ColmapFrame`s (a dict from `read_colmap_frames` or an iterable) as `frames.txt`,
    with COLMAP's header, floats in `repr` precision."""
    frames = _records(frames)
    header = (
        "# Frame list with one line of data per frame:\n"
        "#   FRAME_ID, RIG_ID, RIG_FROM_WORLD[QW, QX, QY, QZ, TX, TY, TZ], NUM_DATA_IDS, "
        "DATA_IDS[] as (SENSOR_TYPE, SENSOR_ID, DATA_ID)\n"
        f"# Number of frames: {len(frames)}"
    )
    rows = (
        [
            frame.frame_id,
            frame.rig_id,
            *_pose(frame.qvec, frame.tvec),
            len(frame.data_ids),
            *(field for data_id in frame.data_ids for field in data_id),
        ]
        for frame in frames
    )
    _write_rows(path, header, rows)


# --- COLMAP binary files


class _BinaryFile:
    """A COLMAP binary file in memory, read from the front; its errors name the file and the
    byte offset (`path:offset`)."""

    def __init__(self, path):
        self.path = path
        with open(path, "rb") as f:
            self.data = f.read()
        self.offset = 0

    def error(self, message: str, offset: int | None = None) -> ValueError:
        return ValueError(
            f"{_where(self.path, self.offset if offset is None else offset)}: {message}"
        )

    def take(self, size: int, what: str) -> int:
        """The offset of the next `size` bytes, which the file moves past."""
        start, left = self.offset, len(self.data) - self.offset
        if size > left:
            raise self.error(f"the file ends inside {what} ({size} bytes needed, {left} left)")
        self.offset = start + size
        return start

    def unpack(self, fmt: struct.Struct, what: str) -> tuple:
        return fmt.unpack_from(self.data, self.take(fmt.size, what))

    def array(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        return np.frombuffer(self.data, dtype, count, self.take(count * dtype.itemsize, what))

    def count(self, what: str, smallest: int) -> int:
        """The uint64 number of records that opens the file, each at least `smallest` bytes."""
        (n,) = self.unpack(_U64, f"the number of {what}")
        left = len(self.data) - self.offset
        if n * smallest > left:
            raise self.error(
                f"{n} {what} need at least {n * smallest} bytes, the file has {left} after the "
                "count",
                0,
            )
        return n

    def name(self, what: str) -> str:
        """A NUL-terminated string (bytes that are not UTF-8 kept by `surrogateescape`)."""
        end = self.data.find(b"\0", self.offset)
        if end < 0:
            raise self.error(f"{what} has no NUL terminator before the end of the file")
        start, self.offset = self.offset, end + 1
        return self.data[start:end].decode("utf-8", "surrogateescape")

    def pose(self, what: str) -> tuple[np.ndarray, np.ndarray]:
        start = self.offset
        pose = np.asarray(self.unpack(_POSE_BIN, what), dtype=np.float64)
        _check_finite(self.path, pose[None], [start])
        _check_quaternions(self.path, pose[None, :4], [start])
        return pose[:4], pose[4:]

    def sensor_type(self, number: int, offset: int) -> str:
        name = _COLMAP_SENSOR_NAMES.get(number)
        if name is None:
            known = ", ".join(f"{n} ({name})" for n, name in _COLMAP_SENSOR_NAMES.items())
            raise self.error(f"unknown sensor type {number}; known: {known}", offset)
        return name

    def finish(self, n: int, what: str) -> None:
        if self.offset != len(self.data):
            raise self.error(f"{len(self.data) - self.offset} bytes after the {n} {what}")


def _pack(fmt: struct.Struct, what: str, *values) -> bytes:
    try:
        return fmt.pack(*values)
    except struct.error as e:  # an id or size outside its binary type
        raise ValueError(
            f"{what}: {values} do not fit COLMAP's binary types ({fmt.format!r}): {e}"
        ) from None


def _fit(values: np.ndarray, dtype, what: str, owner) -> np.ndarray:
    """Integers `values` as `dtype`, or a `ValueError` naming `owner(k)` of the first that does
    not fit."""
    info = np.iinfo(dtype)
    flat = values.reshape(-1)
    bad = (flat < info.min) | (flat > info.max)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(
            f"{owner(k)}: {what} must be in [{info.min}, {info.max}] in COLMAP's binary format, "
            f"got {flat[k]}"
        )
    return values.astype(dtype)


def _write_bytes(path, chunks: list[bytes]) -> None:
    with open(path, "wb") as f:
        f.write(b"".join(chunks))


def read_colmap_cameras_binary(path: str | os.PathLike) -> dict[int, ColmapCamera]:
    """Reads COLMAP's `cameras.bin` into `{camera_id: ColmapCamera}` (in file order).

    Per camera: uint32 `camera_id`, int32 model id, uint64 width and height, then the model's
    float64 parameters.

    Raises:
      ValueError: naming the file and byte offset for a count larger than the file, a
        truncated record, an unknown model id, a non-finite parameter, a repeated camera id or
        bytes after the last camera.
    """
    f = _BinaryFile(path)
    n = f.count("cameras", _CAMERA_BIN.size)
    cameras: dict[int, ColmapCamera] = {}
    for _ in range(n):
        start = f.offset
        camera_id, model_id, width, height = f.unpack(_CAMERA_BIN, "a camera")
        model = _COLMAP_MODEL_NAMES.get(model_id)
        if model is None:
            raise f.error(
                f"camera {camera_id} has unknown model id {model_id}; known: 0 to "
                f"{len(_COLMAP_MODELS) - 1}",
                start + 4,
            )
        count = len(_COLMAP_MODEL_PARAMS[model])
        at = f.offset
        params = f.array(np.dtype("<f8"), count, f"camera {camera_id}'s {model} parameters")
        _check_finite(path, params[None], [at])
        camera = ColmapCamera(camera_id, model, width, height, params.astype(np.float64))
        _insert(cameras, camera_id, camera, _where(path, start), "CAMERA_ID")
    f.finish(n, "cameras")
    return cameras


def write_colmap_cameras_binary(path: str | os.PathLike, cameras) -> None:
    """Writes `ColmapCamera`s (a dict or an iterable) as COLMAP's `cameras.bin`.

    Raises:
      ValueError: for a model without a binary id, parameters that do not match the model, or
        an id or size outside its binary type.
    """
    cameras = _records(cameras)
    chunks = [_U64.pack(len(cameras))]
    for c in cameras:
        if c.model not in _COLMAP_MODEL_IDS:
            raise ValueError(
                f"camera {c.camera_id}: COLMAP's binary format has no id for model {c.model!r}; "
                f"known: {', '.join(_COLMAP_MODEL_IDS)}"
            )
        params = np.asarray(c.params, dtype=np.float64).reshape(-1)
        _check_params(f"camera {c.camera_id}", c.model, len(params))
        values = (c.camera_id, _COLMAP_MODEL_IDS[c.model], c.width, c.height)
        chunks += [
            _pack(_CAMERA_BIN, f"camera {c.camera_id}", *values),
            params.astype("<f8").tobytes(),
        ]
    _write_bytes(path, chunks)


def read_colmap_images_binary(path: str | os.PathLike) -> dict[int, ColmapImage]:
    """Reads COLMAP's `images.bin` into `{image_id: ColmapImage}` (in file order).

    Per image: uint32 `image_id`, float64 `qw qx qy qz tx ty tz`, uint32 `camera_id`, the name
    as NUL-terminated bytes (UTF-8; other bytes kept by `surrogateescape`), uint64 number of
    keypoints, then per keypoint float64 `x y` and the uint64 `point3D_id` (its maximum, -1
    here, for none).

    Raises:
      ValueError: naming the file and byte offset for a count larger than the file, a
        truncated record, a name without its NUL, a non-finite number, a zero quaternion, a
        repeated image id or bytes after the last image.
    """
    f = _BinaryFile(path)
    n = f.count("images", _IMAGE_BIN.size + 1 + _U64.size)
    images: dict[int, ColmapImage] = {}
    for _ in range(n):
        start = f.offset
        image_id, *numbers, camera_id = f.unpack(_IMAGE_BIN, "an image")
        pose = np.asarray(numbers, dtype=np.float64)
        _check_finite(path, pose[None], [start + 4])
        _check_quaternions(path, pose[None, :4], [start + 4])
        name = f.name(f"the name of image {image_id}")
        (m,) = f.unpack(_U64, f"image {image_id}'s number of keypoints")
        at = f.offset
        points = f.array(_POINT2D_BIN, m, f"image {image_id}'s {m} keypoints")
        _check_finite(path, points["xy"], range(at, f.offset, _POINT2D_BIN.itemsize))
        image = ColmapImage(
            image_id=image_id,
            qvec=pose[:4],
            tvec=pose[4:],
            camera_id=camera_id,
            name=name,
            xys=points["xy"].astype(np.float64),
            point3D_ids=points["point3D_id"].astype(np.int64),
        )
        _insert(images, image_id, image, _where(path, start), "IMAGE_ID")
    f.finish(n, "images")
    return images


def write_colmap_images_binary(path: str | os.PathLike, images) -> None:
    """Writes `ColmapImage`s (a dict or an iterable) as COLMAP's `images.bin`.

    Raises:
      ValueError: for keypoints and ids of different lengths, a name with a NUL byte, a
        `point3D_id` below -1, or an id outside its binary type.
    """
    images = _records(images)
    chunks = [_U64.pack(len(images))]
    for image in images:
        xys, ids = _keypoints(image)
        what = f"image {image.image_id}"
        if np.any(ids < -1):
            raise ValueError(f"{what}: point3D_ids must be -1 (none) or ids, got {ids.min()}")
        name = image.name.encode("utf-8", "surrogateescape")
        if b"\0" in name:
            raise ValueError(f"{what}: the name {image.name!r} holds a NUL byte")
        points = np.empty(len(ids), _POINT2D_BIN)
        points["xy"], points["point3D_id"] = xys, ids
        chunks += [
            _pack(
                _IMAGE_BIN, what, image.image_id, *_pose(image.qvec, image.tvec), image.camera_id
            ),
            name + b"\0",
            _U64.pack(len(ids)),
            points.tobytes(),
        ]
    _write_bytes(path, chunks)


def _fixed_parts(starts: np.ndarray, size: int, total: int) -> np.ndarray:
    """The (total,) bool mask of the `size`-byte fixed parts of the records at byte offsets
    `starts` in a `points3D.bin` of `total` bytes; the others are the count and the tracks."""
    edges = np.zeros(total + 1, np.int8)
    edges[starts] = 1
    edges[starts + size] -= 1  # back to 0 where a record without a track follows at once
    return np.cumsum(edges[:-1], dtype=np.int8).view(bool)


def read_colmap_points3D_binary(path: str | os.PathLike) -> dict[int, ColmapPoint3D]:
    """Reads COLMAP's `points3D.bin` into `{point3D_id: ColmapPoint3D}` (in file order).

    Per point: uint64 `point3D_id`, float64 `x y z`, uint8 `r g b`, float64 error, uint64 track
    length, then per track element uint32 `image_id` and uint32 `point2D_idx`.

    Raises:
      ValueError: naming the file and byte offset for a count larger than the file, a
        truncated record, a non-finite number, an id above int64's range, a repeated point id
        or bytes after the last point.
    """
    f = _BinaryFile(path)
    n = f.count("3D points", _POINT3D_BIN.itemsize)
    data, size = f.data, _POINT3D_BIN.itemsize
    # Only the track lengths need a loop (each places the next record); the fixed parts and the
    # tracks are then picked out of the whole file by one mask each, 4x faster than a slice
    # per record (measured on 100k points).
    starts = []
    start = f.offset
    for _ in range(n):
        if start + size > len(data):
            left = len(data) - start
            message = f"the file ends inside a 3D point ({size} bytes needed, {left} left)"
            raise f.error(message, start)
        starts.append(start)
        start += size + 8 * _U64.unpack_from(data, start + size - _U64.size)[0]
        if start > len(data):
            (point3D_id,) = _U64.unpack_from(data, starts[-1])
            f.offset = starts[-1] + size
            raise f.error(f"the file ends inside the track of 3D point {point3D_id}")
    f.offset = start
    f.finish(n, "3D points")
    raw = np.frombuffer(data, np.uint8)
    fixed = _fixed_parts(np.array(starts, dtype=np.int64), size, len(data))
    records = raw[fixed].view(_POINT3D_BIN)
    fixed[: _U64.size] = True  # the count
    tracks = raw[~fixed].view(_TRACK_BIN)
    big = records["point3D_id"] > np.iinfo(np.int64).max
    if np.any(big):
        k = int(np.argmax(big))
        raise f.error(f"point3D_id {records['point3D_id'][k]} is above int64's range", starts[k])
    xyz, error = records["xyz"].astype(np.float64), records["error"].astype(np.float64)
    _check_finite(path, np.column_stack([xyz, error]), [s + 8 for s in starts])
    ids, rgb = records["point3D_id"].astype(np.int64), records["rgb"].astype(np.int64)
    image_ids = tracks["image_id"].astype(np.int64)
    idxs = tracks["point2D_idx"].astype(np.int64)
    bounds = np.concatenate([[0], np.cumsum(records["track_length"].astype(np.int64))]).tolist()
    points = {
        point3D_id: ColmapPoint3D(point3D_id, x, c, e, image_ids[a:b], idxs[a:b])
        for point3D_id, x, c, e, a, b in zip(
            ids.tolist(), xyz, rgb, error.tolist(), bounds[:-1], bounds[1:]
        )
    }
    if len(points) != n:
        seen = set()
        for k, point3D_id in enumerate(ids.tolist()):
            if point3D_id in seen:
                raise f.error(f"POINT3D_ID {point3D_id} appears twice", starts[k])
            seen.add(point3D_id)
    return points


def write_colmap_points3D_binary(path: str | os.PathLike, points) -> None:
    """Writes `ColmapPoint3D`s (a dict or an iterable) as COLMAP's `points3D.bin`.

    Raises:
      ValueError: for a track whose two arrays differ in length, or an id, colour or
        `point2D_idx` outside its binary type.
    """
    points = _records(points)
    tracks = [_track(p) for p in points]
    image_ids, lengths = _flat([image_ids for image_ids, _ in tracks])
    idxs, _ = _flat([idxs for _, idxs in tracks])

    def point(k: int) -> str:
        return f"point {points[k].point3D_id}"

    records = np.empty(len(points), _POINT3D_BIN)
    ids = np.array([p.point3D_id for p in points], dtype=np.int64)
    records["point3D_id"] = _fit(ids, np.uint64, "point3D_id", point)
    records["xyz"] = np.array([np.asarray(p.xyz, np.float64) for p in points]).reshape(-1, 3)
    rgb = np.array([np.asarray(p.rgb, np.int64) for p in points]).reshape(-1, 3)
    records["rgb"] = _fit(rgb, np.uint8, "R G B", lambda k: point(k // 3))
    records["error"] = [float(p.error) for p in points]
    records["track_length"] = lengths
    elements = np.empty(len(image_ids), _TRACK_BIN)
    for field, values in (("image_id", image_ids), ("point2D_idx", idxs)):
        elements[field] = _fit(values, np.uint32, field, lambda k: point(_owner(lengths, k)[0]))
    size = _POINT3D_BIN.itemsize
    starts = _U64.size + np.arange(len(points)) * size + 8 * (np.cumsum(lengths) - lengths)
    total = _U64.size + len(points) * size + 8 * len(image_ids)
    out = np.empty(total, np.uint8)
    fixed = _fixed_parts(starts, size, total)
    out[fixed] = records.view(np.uint8)
    out[: _U64.size] = np.frombuffer(_U64.pack(len(points)), np.uint8)
    fixed[: _U64.size] = True
    out[~fixed] = elements.view(np.uint8)
    _write_bytes(path, [out.tobytes()])


def read_colmap_rigs_binary(path: str | os.PathLike) -> dict[int, ColmapRig]:
    """Reads COLMAP's `rigs.bin` into `{rig_id: ColmapRig}` (in file order).

    Per rig: uint32 `rig_id`, uint32 number of sensors, then (if any) the reference sensor as
    int32 sensor type and uint32 sensor id, and per other sensor its type and id, a uint8
    `has_pose` and, where it is 1, `sensor_from_rig` as float64 `qw qx qy qz tx ty tz`.

    Raises:
      ValueError: naming the file and byte offset for a count larger than the file, a
        truncated record, an unknown sensor type, `has_pose` other than 0 or 1, a non-finite
        number, a zero quaternion, a repeated rig id or bytes after the last rig.
    """
    f = _BinaryFile(path)
    n = f.count("rigs", _RIG_BIN.size)
    rigs: dict[int, ColmapRig] = {}
    for _ in range(n):
        start = f.offset
        rig_id, count = f.unpack(_RIG_BIN, "a rig")
        what = f"rig {rig_id}'s sensors"
        ref_sensor = None
        if count > 0:
            at = f.offset
            kind, sensor_id = f.unpack(_SENSOR_BIN, what)
            ref_sensor = (f.sensor_type(kind, at), sensor_id)
        sensors = []
        for _ in range(count - 1):
            at = f.offset
            kind, sensor_id = f.unpack(_SENSOR_BIN, what)
            (has_pose,) = f.unpack(_U8, what)
            if has_pose not in (0, 1):
                raise f.error(f"has_pose must be 0 or 1, got {has_pose}", f.offset - 1)
            qvec, tvec = f.pose(what) if has_pose else (None, None)
            sensors.append(ColmapRigSensor(f.sensor_type(kind, at), sensor_id, qvec, tvec))
        rig = ColmapRig(rig_id, ref_sensor, tuple(sensors))
        _insert(rigs, rig_id, rig, _where(path, start), "RIG_ID")
    f.finish(n, "rigs")
    return rigs


def _sensor_bytes(what: str, sensor_type: str, sensor_id: int) -> bytes:
    if sensor_type not in _COLMAP_SENSOR_TYPES:
        raise ValueError(
            f"{what}: sensor type must be one of {', '.join(_COLMAP_SENSOR_TYPES)}, got "
            f"{sensor_type!r}"
        )
    return _pack(_SENSOR_BIN, what, _COLMAP_SENSOR_TYPES[sensor_type], sensor_id)


def write_colmap_rigs_binary(path: str | os.PathLike, rigs) -> None:
    """Writes `ColmapRig`s (a dict or an iterable) as COLMAP's `rigs.bin`.

    Raises:
      ValueError: for sensors without a reference sensor, an unknown sensor type, a pose with
        only one of `qvec` and `tvec`, or an id outside its binary type.
    """
    rigs = _records(rigs)
    chunks = [_U64.pack(len(rigs))]
    for rig in rigs:
        what = f"rig {rig.rig_id}"
        if rig.ref_sensor is None and rig.sensors:
            raise ValueError(f"{what}: a rig with sensors needs a ref_sensor")
        count = len(rig.sensors) + (rig.ref_sensor is not None)
        chunks.append(_pack(_RIG_BIN, what, rig.rig_id, count))
        if rig.ref_sensor is not None:
            chunks.append(_sensor_bytes(what, *rig.ref_sensor))
        for sensor in rig.sensors:
            pose = _sensor_from_rig(sensor)
            chunks += [_sensor_bytes(what, sensor.sensor_type, sensor.sensor_id)]
            chunks += [_U8.pack(0)] if pose is None else [_U8.pack(1), _POSE_BIN.pack(*pose)]
    _write_bytes(path, chunks)


def read_colmap_frames_binary(path: str | os.PathLike) -> dict[int, ColmapFrame]:
    """Reads COLMAP's `frames.bin` into `{frame_id: ColmapFrame}` (in file order).

    Per frame: uint32 `frame_id`, uint32 `rig_id`, `rig_from_world` as float64
    `qw qx qy qz tx ty tz`, uint32 number of data ids, then per data id int32 sensor type,
    uint32 sensor id and uint64 data id.

    Raises:
      ValueError: naming the file and byte offset for a count larger than the file, a
        truncated record, an unknown sensor type, a non-finite number, a zero quaternion, a
        repeated frame id or bytes after the last frame.
    """
    f = _BinaryFile(path)
    n = f.count("frames", _FRAME_BIN.size)
    frames: dict[int, ColmapFrame] = {}
    for _ in range(n):
        start = f.offset
        frame_id, rig_id, *numbers, count = f.unpack(_FRAME_BIN, "a frame")
        pose = np.asarray(numbers, dtype=np.float64)
        _check_finite(path, pose[None], [start + 8])
        _check_quaternions(path, pose[None, :4], [start + 8])
        data_ids = []
        for _ in range(count):
            at = f.offset
            kind, sensor_id, data_id = f.unpack(_DATA_ID_BIN, f"frame {frame_id}'s data ids")
            data_ids.append((f.sensor_type(kind, at), sensor_id, data_id))
        frame = ColmapFrame(frame_id, rig_id, pose[:4], pose[4:], tuple(data_ids))
        _insert(frames, frame_id, frame, _where(path, start), "FRAME_ID")
    f.finish(n, "frames")
    return frames


def write_colmap_frames_binary(path: str | os.PathLike, frames) -> None:
    """Writes `ColmapFrame`s (a dict or an iterable) as COLMAP's `frames.bin`.

    Raises:
      ValueError: for an unknown sensor type or an id outside its binary type.
    """
    frames = _records(frames)
    chunks = [_U64.pack(len(frames))]
    for frame in frames:
        what = f"frame {frame.frame_id}"
        pose = _pose(frame.qvec, frame.tvec)
        chunks.append(
            _pack(_FRAME_BIN, what, frame.frame_id, frame.rig_id, *pose, len(frame.data_ids))
        )
        for sensor_type, sensor_id, data_id in frame.data_ids:
            sensor = _sensor_bytes(what, sensor_type, sensor_id)
            chunks += [sensor, _pack(_U64, what, data_id)]
    _write_bytes(path, chunks)


# --- COLMAP model directories

# Each part of a model: its reader and writer of each kind of file.
_COLMAP_PARTS = {
    "cameras": {
        ".txt": (read_colmap_cameras, write_colmap_cameras),
        ".bin": (read_colmap_cameras_binary, write_colmap_cameras_binary),
    },
    "images": {
        ".txt": (read_colmap_images, write_colmap_images),
        ".bin": (read_colmap_images_binary, write_colmap_images_binary),
    },
    "points3D": {
        ".txt": (read_colmap_points3D, write_colmap_points3D),
        ".bin": (read_colmap_points3D_binary, write_colmap_points3D_binary),
    },
    "rigs": {
        ".txt": (read_colmap_rigs, write_colmap_rigs),
        ".bin": (read_colmap_rigs_binary, write_colmap_rigs_binary),
    },
    "frames": {
        ".txt": (read_colmap_frames, write_colmap_frames),
        ".bin": (read_colmap_frames_binary, write_colmap_frames_binary),
    },
}
_COLMAP_OPTIONAL = ("rigs", "frames")


def read_colmap_model(directory: str | os.PathLike) -> ColmapModel:
    """Reads a COLMAP model directory: binary (`cameras.bin`, `images.bin`, `points3D.bin`)
    where `cameras.bin` exists, else text (`cameras.txt`, ...); `rigs` and `frames`
    (COLMAP 3.12 and later) where their file exists.

    Besides each file's own checks, it checks the parts against each other: each image's
    camera exists, each keypoint's 3D point exists (or is -1), each track element's image
    exists and has the keypoint; with rigs and frames, each frame's rig and camera images
    exist, each image is in a frame, and each camera sensor of a rig exists.

    Raises:
      FileNotFoundError: naming the directory where neither `cameras.bin` nor `cameras.txt`
        exists, or a missing `images` or `points3D` file.
      ValueError: from the file readers (file and line, or file and byte offset), or naming
        the file and the record for parts that do not fit together.
    """
    directory = os.fspath(directory)
    binary = os.path.exists(os.path.join(directory, "cameras.bin"))
    suffix = ".bin" if binary else ".txt"
    if not binary and not os.path.exists(os.path.join(directory, "cameras.txt")):
        raise FileNotFoundError(
            f"{directory}: no COLMAP model here (neither cameras.bin nor cameras.txt)"
        )
    files = {part: os.path.join(directory, part + suffix) for part in _COLMAP_PARTS}
    parts = {
        part: kinds[suffix][0](files[part])
        for part, kinds in _COLMAP_PARTS.items()
        if part not in _COLMAP_OPTIONAL or os.path.exists(files[part])
    }
    model = ColmapModel(**parts)
    _check_colmap_model(model, files)
    return model


def write_colmap_model(
    directory: str | os.PathLike, model: ColmapModel, *, binary: bool = True
) -> None:
    """Writes a `ColmapModel` to `directory` (created if needed) as COLMAP's binary files
    (`cameras.bin`, ...) or, with `binary=False`, its text files; `rigs` and `frames` where
    they are not None. Other files in the directory are left as they are (and
    `read_colmap_model` reads the binary files where both kinds are there)."""
    os.makedirs(directory, exist_ok=True)
    suffix = ".bin" if binary else ".txt"
    for part, kinds in _COLMAP_PARTS.items():
        records = getattr(model, part)
        if records is not None:
            kinds[suffix][1](os.path.join(directory, part + suffix), records)


def _flat(arrays: list) -> tuple[np.ndarray, np.ndarray]:
    """`(values, lengths)`: int64 arrays end to end, and the length of each."""
    lengths = np.array([len(values) for values in arrays], dtype=np.int64)
    return np.concatenate([np.zeros(0, np.int64), *arrays], dtype=np.int64), lengths


def _owner(lengths: np.ndarray, k: int) -> tuple[int, int]:
    """`(i, j)`: element `k` of arrays end to end (`_flat`) is element `j` of array `i`."""
    ends = np.cumsum(lengths)
    i = int(np.searchsorted(ends, k, side="right"))
    return i, k - int(ends[i] - lengths[i])


def _check_colmap_model(model: ColmapModel, files: dict[str, str]) -> None:
    """`ValueError`s naming the file and record where the parts of a model do not fit: the
    keypoints and tracks are checked as flat arrays (a model holds millions of them)."""
    images, points3D = list(model.images.values()), list(model.points3D.values())
    for image in images:
        if image.camera_id not in model.cameras:
            raise ValueError(
                f"{files['images']}: image {image.image_id} has camera {image.camera_id}, which "
                f"{files['cameras']} does not have"
            )
    # Each keypoint's 3D point.
    keypoint_ids, counts = _flat([image.point3D_ids for image in images])
    known = np.fromiter(model.points3D, np.int64, len(points3D))
    missing = (keypoint_ids != -1) & ~np.isin(keypoint_ids, known)
    if np.any(missing):
        k = int(np.argmax(missing))
        i, j = _owner(counts, k)
        raise ValueError(
            f"{files['images']}: image {images[i].image_id}'s keypoint {j} has 3D point "
            f"{keypoint_ids[k]}, which {files['points3D']} does not have"
        )
    # Each track element's image and keypoint.
    track_images, lengths = _flat([p.image_ids for p in points3D])
    track_idxs, _ = _flat([p.point2D_idxs for p in points3D])
    image_ids = np.array([image.image_id for image in images], dtype=np.int64)
    order = np.argsort(image_ids)
    at = np.searchsorted(image_ids[order], track_images)
    found = at < len(images)
    found[found] = image_ids[order][at[found]] == track_images[found]
    size = np.zeros_like(track_idxs)
    size[found] = counts[order][at[found]]
    bad = ~found | (track_idxs < 0) | (track_idxs >= size)
    if np.any(bad):
        k = int(np.argmax(bad))
        i, j = _owner(lengths, k)
        where = f"{files['points3D']}: point {points3D[i].point3D_id}'s track element {j}"
        if not found[k]:
            raise ValueError(
                f"{where} has image {track_images[k]}, which {files['images']} does not have"
            )
        raise ValueError(
            f"{where} has keypoint {track_idxs[k]} of image {track_images[k]}, which has "
            f"{size[k]} keypoints"
        )
    _check_colmap_rigs(model, files)


def _check_colmap_rigs(model: ColmapModel, files: dict[str, str]) -> None:
    rigs, frames = model.rigs, model.frames
    for rig in (rigs or {}).values():
        sensors = [rig.ref_sensor] if rig.ref_sensor is not None else []
        for sensor_type, sensor_id in sensors + [(s.sensor_type, s.sensor_id) for s in rig.sensors]:
            if sensor_type == "CAMERA" and sensor_id not in model.cameras:
                raise ValueError(
                    f"{files['rigs']}: rig {rig.rig_id} has camera {sensor_id}, which "
                    f"{files['cameras']} does not have"
                )
    if frames is None:
        return
    framed = set()
    for frame in frames.values():
        if rigs is not None and frame.rig_id not in rigs:
            raise ValueError(
                f"{files['frames']}: frame {frame.frame_id} has rig {frame.rig_id}, which "
                f"{files['rigs']} does not have"
            )
        for sensor_type, _, data_id in frame.data_ids:
            if sensor_type == "CAMERA":
                if data_id not in model.images:
                    raise ValueError(
                        f"{files['frames']}: frame {frame.frame_id} has image {data_id}, which "
                        f"{files['images']} does not have"
                    )
                framed.add(data_id)
    for image_id in model.images:
        if image_id not in framed:
            raise ValueError(
                f"{files['images']}: image {image_id} is in no frame of {files['frames']}"
            )


# --- BAL: "Bundle Adjustment in the Large" (Agarwal et al. 2010) ------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class BALProblem:
    """A BAL problem file (grail.cs.washington.edu/projects/bal).

    Attributes:
      cameras: (n, 9) float64 `(w, t, f, k1, k2)`: rotation vector, translation, focal length
        and radial distortion (`lsq.bal_reprojection` gives the model).
      points: (p, 3) float64 world points.
      camera_index, point_index: (m,) int64 the camera and the point of each observation.
      observations: (m, 2) float64 image coordinates, the origin at the image centre.
    """

    cameras: np.ndarray
    points: np.ndarray
    camera_index: np.ndarray
    point_index: np.ndarray
    observations: np.ndarray


def read_bal(path: str | os.PathLike) -> BALProblem:
    """Reads a BAL problem: a line `n p m`, m lines `camera point x y`, then the 9 n camera
    and 3 p point parameters (one per line in the published files; any split is read). Files
    ending in `.bz2`, as they are published, are decompressed on the fly.

    Raises:
      ValueError: naming the file and line for a bad header, a short or non-number line, an
        index outside the cameras or points, too few parameters (the last line) or too many.
    """
    lines = _lines(path)
    first = next(lines, None)
    if first is None:
        raise ValueError(f"{os.fspath(path)}: empty file, expected the header n p m")
    number, text = first
    header = text.split()
    if len(header) != 3:
        raise ValueError(f"{_where(path, number)}: expected the header n p m, got {text[:80]!r}")
    n, p, m = (_integer(path, number, f, "the header's n p m") for f in header)
    if min(n, p, m) < 0:
        raise ValueError(f"{_where(path, number)}: negative count in the header {text!r}")
    indices = np.zeros((m, 2), np.int64)
    observations = np.zeros((m, 2), np.float64)
    for k in range(m):
        entry = next(lines, None)
        if entry is None:
            raise ValueError(f"{_where(path, number)}: the file ends after {k} of {m} observations")
        number, text = entry
        fields = text.split()
        if len(fields) != 4:
            raise ValueError(
                f"{_where(path, number)}: expected camera point x y, got {text[:80]!r}"
            )
        camera, point = (_integer(path, number, f, "the camera and point") for f in fields[:2])
        if not (0 <= camera < n and 0 <= point < p):
            raise ValueError(
                f"{_where(path, number)}: camera {camera} / point {point} outside the {n} "
                f"cameras / {p} points"
            )
        indices[k] = camera, point
        observations[k] = _numbers(path, number, fields[2:])
    size = 9 * n + 3 * p
    parameters: list[float] = []
    for number, text in lines:
        if len(parameters) >= size:
            raise ValueError(f"{_where(path, number)}: more than the {size} parameters 9 n + 3 p")
        parameters += _numbers(path, number, text.split())
    if len(parameters) != size:
        raise ValueError(
            f"{_where(path, number)}: {len(parameters)} parameters, expected 9 n + 3 p = {size}"
        )
    values = np.asarray(parameters, np.float64)
    return BALProblem(
        cameras=values[: 9 * n].reshape(n, 9),
        points=values[9 * n :].reshape(p, 3),
        camera_index=indices[:, 0].copy(),
        point_index=indices[:, 1].copy(),
        observations=observations,
    )


def write_bal(path: str | os.PathLike, problem: BALProblem) -> None:
    """Writes a `BALProblem` in BAL's layout (parameters one per line), floats in `repr`
    precision; a name ending in `.bz2` is compressed."""
    cameras = np.asarray(problem.cameras, np.float64).reshape(-1, 9)
    points = np.asarray(problem.points, np.float64).reshape(-1, 3)
    rows = np.stack([problem.camera_index, problem.point_index], -1).astype(np.int64)
    uv = np.asarray(problem.observations, np.float64).reshape(len(rows), 2)
    lines = [f"{len(cameras)} {len(points)} {len(rows)}"]
    lines += [
        f"{c} {q} {_text(x)} {_text(y)}" for (c, q), (x, y) in zip(rows.tolist(), uv.tolist())
    ]
    lines += [_text(x) for x in np.concatenate([cameras.ravel(), points.ravel()]).tolist()]
    with _open_text(path, "w") as f:
        f.write("\n".join(lines) + "\n")


# --- Pose graphs: g2o (`VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`, `VERTEX_SE2`, `EDGE_SE2`) and TORO /
# GTSAM (`VERTEX3`, `EDGE3`, `VERTEX2`, `EDGE2`) ---------------------------------------------

# (v, omega) <-> (omega, v): the permutation of a 6-vector that swaps its two halves (its own
# inverse). An information matrix M in one order is M[P][:, P] in the other: P M P^T, every
# block moved, the off-diagonal ones included.
_SWAP_HALVES = np.array([3, 4, 5, 0, 1, 2])


@dataclasses.dataclass(frozen=True)
class _RotationText:
    """The rotation numbers a pose graph was read from, per vertex and per edge.

    `kind` is `"quaternion_xyzw"` (g2o 3D), `"rpy"` (TORO 3D) or `"angle"` (planar, g2o and
    TORO alike). A writer of the same kind writes these numbers again for each rotation that
    they still give bit for bit, so that a read -> write -> read cycle is exact (a matrix does
    not determine the file's numbers).
    """

    kind: str
    vertices: np.ndarray | None
    edges: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class PoseGraph:
    """A pose graph, 3D or planar: vertices with poses, and edges with relative-pose measurements.

    The host-side container of `read_g2o`, `read_toro3d` and `read_toro2d`: NumPy arrays,
    float64 numbers, int64 ids and indices. A 3D graph has SE(3) frames and 6x6 information
    matrices in `(v, omega)` order; a planar graph (`planar` is True) has SE(2) frames
    `[[R(theta), t], [0, 1]]` and 3x3 information matrices in `(v_x, v_y, theta)` order. The
    measurements decide which: (m, 3, 3) ones make a planar graph.

    Attributes:
      ids: (n,) int64 vertex ids, in the order of first appearance in the file: the order of
        the vertex lines, or, in a file without vertex lines, the order in which the edges
        name them (`id1` before `id2`, line by line).
      poses: (n, 4, 4) float64 rigid frames `T_world_vertex` (vertex -> world), or (n, 3, 3)
        for a planar graph: row `r` is the pose of vertex `ids[r]`. `None` when the file has
        no vertex lines (GTSAM's `sphere2500.txt` has only edges).
      edges: (m, 2) int64 row indices into `ids` and `poses` (not the file's ids): edge `k`
        goes from vertex `i = ids[edges[k, 0]]` to vertex `j = ids[edges[k, 1]]`.
      measurements: (m, 4, 4) float64 `T_i_j`, or (m, 3, 3) for a planar graph: the measured
        pose of vertex `j` in the frame of vertex `i`, as in GTSAM's `BetweenFactor<Pose3>`
        (`<Pose2>`): with `T_i = T_world_i`, the residual of edge `k` is
        `se3.log(inv(Z) @ inv(T_i) @ T_j)`, `(v, omega)` (`se2.log(...)`, `(v_x, v_y, theta)`).
      information: (m, 6, 6) float64 symmetric positive definite information matrices
        (inverse covariances) of those residuals, in jaxframes' tangent order `(v, omega)`:
        translation first, then rotation. GTSAM's order `(omega, v)` is
        `information[:, P][:, :, P]` with `P = [3, 4, 5, 0, 1, 2]`. For a planar graph
        (m, 3, 3) in the order `(v_x, v_y, theta)`, which is GTSAM's `Pose2` order too.
      fixed: (n,) bool, True for the vertices that `FIX` lines name (held constant by a
        solver); all False when not given.

    A graph that a reader returns also keeps, privately, the rotation numbers of the file
    (quaternions or angles): a matrix does not determine them, and the writers use them for
    the rotations that are still the same, so that writing what was read is exact.
    """

    ids: np.ndarray
    poses: np.ndarray | None
    edges: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    fixed: np.ndarray = None  # pyright: ignore[reportAssignmentType]
    _rotation_text: _RotationText | None = dataclasses.field(default=None, init=False, repr=False)

    @property
    def planar(self) -> bool:
        """Whether the graph is planar (SE(2)): its measurements are (m, 3, 3)."""
        return np.shape(self.measurements)[1:] == (3, 3)

    def __post_init__(self):
        if np.ndim(self.ids) != 1:
            raise ValueError(f"ids must have shape (n,), got {np.shape(self.ids)}")
        n, m = np.shape(self.ids)[0], np.shape(self.edges)[0]
        frame, tangent = (3, 3) if self.planar else (4, 6)
        expected = {
            "ids": (n,),
            "poses": (n, frame, frame),
            "edges": (m, 2),
            "measurements": (m, frame, frame),
            "information": (m, tangent, tangent),
            "fixed": (n,),
        }
        if self.fixed is None:
            object.__setattr__(self, "fixed", np.zeros(n, dtype=bool))
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                kind = (
                    "a planar graph, as its (m, 3, 3) measurements say"
                    if self.planar
                    else "a 3D graph, as its measurements are not (m, 3, 3); a planar graph "
                    "has (n, 3, 3) poses, (m, 3, 3) measurements and (m, 3, 3) information"
                )
                raise ValueError(
                    f"PoseGraph.{name} must have shape {shape} for {n} vertices and {m} edges, "
                    f"got {np.shape(value)} ({kind})"
                )


def _rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations `Rz(yaw) @ Ry(pitch) @ Rx(roll)` of (..., 3) `roll, pitch, yaw`.

    GTSAM's `Rot3::Ypr(yaw, pitch, roll)` (= `Rot3::RzRyRx(roll, pitch, yaw)`), which its
    dataset.cpp uses for VERTEX3 and EDGE3; SciPy's `from_euler("xyz", [roll, pitch, yaw])`.
    """
    cr, cp, cy = np.moveaxis(np.cos(rpy), -1, 0)
    sr, sp, sy = np.moveaxis(np.sin(rpy), -1, 0)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def _matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """(..., 3) `roll, pitch, yaw` of (..., 3, 3) rotations, the inverse of `_rpy_to_matrix`.

    Yaw from the first column, then roll and pitch from `Rz(-yaw) @ R = Ry(pitch) @ Rx(roll)`,
    whose entries are of order one, so the angles are consistent with the computed yaw and
    accurate at and near gimbal lock (`pitch = +-pi/2`; where the first column is exactly
    `(0, 0, -+1)`, yaw is 0).
    """
    yaw = np.arctan2(R[..., 1, 0] + 0.0, R[..., 0, 0] + 0.0)  # + 0.0: atan2(0, -0) is pi
    cy, sy = np.cos(yaw), np.sin(yaw)
    m00 = cy * R[..., 0, 0] + sy * R[..., 1, 0]
    m11 = cy * R[..., 1, 1] - sy * R[..., 0, 1]
    m12 = cy * R[..., 1, 2] - sy * R[..., 0, 2]
    pitch = np.arctan2(-R[..., 2, 0], m00)
    roll = np.arctan2(-m12, m11)
    return np.stack([roll, pitch, yaw], axis=-1)


def _angle_to_matrix(theta: np.ndarray) -> np.ndarray:
    """(..., 2, 2) rotations `[[cos, -sin], [sin, cos]]` of (...) angles (GTSAM's `Rot2`)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


@dataclasses.dataclass(frozen=True, eq=False)
class _GraphFormat:
    """What distinguishes the four text formats of pose graphs (g2o and TORO, 3D and planar)."""

    name: str  # the reader's name, for messages
    vertex: str
    edge: str
    translation: str  # the translation fields after the id(s), as in messages
    rotation: str  # the rotation fields after them
    kind: str  # _RotationText.kind
    information: str  # the information fields after them, as in messages
    # (row, column) in jaxframes' tangent order of each information number of an edge line,
    # in the order of the file.
    information_index: tuple[np.ndarray, np.ndarray]
    default_information: bool = False  # whether the reader takes `default_information=`
    skipped: tuple[str, ...] = ()  # tags checked and skipped, as GTSAM's loaders skip them

    @property
    def planar(self) -> bool:
        return self.kind == "angle"

    @property
    def graph_kind(self) -> str:
        return "planar" if self.planar else "3D"

    @property
    def translation_width(self) -> int:
        return len(self.translation.split())

    @property
    def pose_width(self) -> int:
        """The numbers of a pose: translation, then rotation."""
        return self.translation_width + len(self.rotation.split())

    @property
    def tangent(self) -> int:
        return 3 if self.planar else 6

    def to_matrix(self, rotation: np.ndarray) -> np.ndarray:
        if self.kind == "angle":
            return _angle_to_matrix(rotation[..., 0])
        if self.kind == "rpy":
            return _rpy_to_matrix(rotation)
        return _host.quaternion_to_matrix(rotation[..., [3, 0, 1, 2]])

    def from_matrix(self, R: np.ndarray) -> np.ndarray:
        if self.kind == "angle":  # in (-pi, pi]: + 0.0 turns atan2(-0, -1) = -pi into pi
            return np.arctan2(R[..., 1, 0] + 0.0, R[..., 0, 0] + 0.0)[..., None]
        if self.kind == "rpy":
            return _matrix_to_rpy(R)
        return _host.matrix_to_quaternion(R)[..., [1, 2, 3, 0]]

    def canonical(self, rotation: np.ndarray) -> np.ndarray:
        """The same numbers, a quaternion negated where its sign is not canonical: the same
        matrix, bit for bit, signed zeros included (each term of `quaternion_to_matrix` is a
        product of two components, and `(-a) (-b)` is `a b` exactly)."""
        if self.kind != "quaternion_xyzw":
            return rotation
        q_wxyz = rotation[..., [3, 0, 1, 2]]
        first = np.take_along_axis(q_wxyz, np.argmax(q_wxyz != 0, axis=-1)[..., None], axis=-1)
        return np.where(first < 0, -rotation, rotation)

    def frames(self, path, numbers: np.ndarray, lines: list[int]) -> np.ndarray:
        """(k, 4, 4) frames, or (k, 3, 3) planar ones, of the (k, pose_width) numbers of k
        poses read from `lines`; a quaternion of norm 0 is an error naming its line."""
        d = self.translation_width
        if self.kind == "quaternion_xyzw":
            _check_quaternions(path, numbers[:, [d + 3, d, d + 1, d + 2]], lines)
        R = self.to_matrix(numbers[:, d:])
        if not self.planar:
            return _host.assemble(R, numbers[:, :d])
        T = np.zeros((len(numbers), 3, 3))
        T[:, :2, :2], T[:, :2, 2], T[:, 2, 2] = R, numbers[:, :2], 1.0
        return T


_G2O = _GraphFormat(
    "read_g2o",
    "VERTEX_SE3:QUAT",
    "EDGE_SE3:QUAT",
    "x y z",
    "qx qy qz qw",
    "quaternion_xyzw",
    "21 upper-triangular information entries",
    np.triu_indices(6),  # row-major upper triangle; g2o's order is (v, omega) already
)
_G2O_2D = _GraphFormat(
    "read_g2o",
    "VERTEX_SE2",
    "EDGE_SE2",
    "x y",
    "theta",
    "angle",
    "6 upper-triangular information entries",
    np.triu_indices(3),  # over (x, y, theta): g2o's types_slam2d, GTSAM's NoiseFormatG2O
)
_TORO = _GraphFormat(
    "read_toro3d",
    "VERTEX3",
    "EDGE3",
    "x y z",
    "roll pitch yaw",
    "rpy",
    "21 upper-triangular information entries",
    # GTSAM's load3D takes EDGE3's 21 numbers as the upper triangle of the information in its
    # own tangent order (omega, v) (dataset.cpp, `operator>>(istream&, Matrix6&)`).
    (_SWAP_HALVES[np.triu_indices(6)[0]], _SWAP_HALVES[np.triu_indices(6)[1]]),
    default_information=True,
)
_TORO_2D = _GraphFormat(
    "read_toro2d",
    "VERTEX2",
    "EDGE2",
    "x y",
    "theta",
    "angle",
    "6 information entries I11 I12 I22 I33 I13 I23",
    # TORO's `inf_ff inf_fs inf_ss inf_rr inf_fr inf_sr` over (forward, sideward, rotation) =
    # (x, y, theta), as GTSAM's load2D reads it with NoiseFormatTORO (dataset.cpp,
    # `createNoiseModel`).
    (np.array([0, 0, 1, 2, 0, 1]), np.array([0, 1, 1, 2, 2, 2])),
    default_information=True,
    skipped=("EQUIV",),  # TORO's `EQUIV id1 id2` (merge two nodes), which load2D skips
)
_FORMAT_OF_TAG = {
    tag: fmt for fmt in (_G2O, _G2O_2D, _TORO, _TORO_2D) for tag in (fmt.vertex, fmt.edge)
}


def _read_graph(path, formats: tuple[_GraphFormat, ...], default_information=None) -> PoseGraph:
    """The graph of a file in one of `formats` (one reader's), which the first vertex or edge
    line chooses; a file without either is read as `formats[0]`."""
    reader = formats[0].name
    skipped = [tag for f in formats for tag in f.skipped]
    tags = [tag for f in formats for tag in (f.vertex, f.edge)] + ["FIX"] + skipped
    reads = f"{reader} reads {', '.join(tags[:-1])} and {tags[-1]} lines"
    fmt, first = formats[0], None  # first: (line, tag) of the first vertex or edge line
    vertex_rows: dict[int, int] = {}  # id -> row
    vertex_lines: list[int] = []
    vertex_numbers: list[list[float]] = []
    edge_ids: list[tuple[int, int]] = []
    edge_lines: list[int] = []
    edge_numbers: list[list[float]] = []
    edge_information: list[list[float] | None] = []
    fixed: list[tuple[int, int]] = []  # (id, line)
    for number, text in _lines(path):
        where = _where(path, number)
        fields = text.split()
        tag = fields[0]
        line_format = _FORMAT_OF_TAG.get(tag)
        if tag == "FIX":
            if len(fields) < 2:
                raise ValueError(f"{where}: FIX needs at least one vertex id")
            fixed += [(_id(path, number, f, "the FIX vertex id"), number) for f in fields[1:]]
            continue
        if tag in skipped:
            if len(fields) != 3:
                raise ValueError(f"{where}: {tag} needs two vertex ids, got {text[:80]!r}")
            for field in fields[1:]:
                _id(path, number, field, f"the {tag} vertex id")
            continue
        if line_format is None:
            raise ValueError(f"{where}: unknown tag {tag!r}: {reads}")
        if line_format not in formats:
            raise ValueError(f"{where}: {reads}, got {tag} (read by {line_format.name})")
        if first is None:
            fmt, first = line_format, (number, tag)
        elif line_format is not fmt:
            raise ValueError(
                f"{where}: a {line_format.graph_kind} {tag} line in a {fmt.graph_kind} file "
                f"(line {first[0]}: {first[1]}): {reader} reads a 3D or a planar graph, not both"
            )
        pose_width = fmt.pose_width
        if tag == fmt.vertex:
            if len(fields) != 2 + pose_width:
                raise ValueError(
                    f"{where}: {tag} needs id {fmt.translation} {fmt.rotation} "
                    f"({1 + pose_width} fields after the tag), got {len(fields) - 1}: "
                    f"{text[:80]!r}"
                )
            vertex_id = _id(path, number, fields[1], "the vertex id")
            if vertex_id in vertex_rows:
                first_line = vertex_lines[vertex_rows[vertex_id]]
                raise ValueError(
                    f"{where}: vertex id {vertex_id} appears twice (first on line {first_line})"
                )
            vertex_rows[vertex_id] = len(vertex_numbers)
            vertex_lines.append(number)
            vertex_numbers.append(_numbers(path, number, fields[2:]))
        else:
            count = len(fmt.information_index[0])
            bare = default_information is not None and len(fields) == 3 + pose_width
            if len(fields) != 3 + pose_width + count and not bare:
                hint = (
                    " (pass default_information= for a file whose edges have none)"
                    if fmt.default_information and len(fields) == 3 + pose_width
                    else ""
                )
                raise ValueError(
                    f"{where}: {tag} needs id1 id2 {fmt.translation} {fmt.rotation} and the "
                    f"{fmt.information} ({2 + pose_width + count} fields after the tag), got "
                    f"{len(fields) - 1}{hint}: {text[:80]!r}"
                )
            id1 = _id(path, number, fields[1], "the first vertex id")
            id2 = _id(path, number, fields[2], "the second vertex id")
            if id1 == id2:
                raise ValueError(f"{where}: {tag} from vertex {id1} to itself")
            values = _numbers(path, number, fields[3:])
            edge_ids.append((id1, id2))
            edge_lines.append(number)
            edge_numbers.append(values[:pose_width])
            edge_information.append(None if bare else values[pose_width:])

    # Vertices.
    d = fmt.translation_width
    vertices = np.asarray(vertex_numbers, dtype=np.float64).reshape(-1, fmt.pose_width)
    poses = None
    if vertex_rows:
        poses = fmt.frames(path, vertices, vertex_lines)
    else:  # ids in the order the edges name them
        for id1, id2 in edge_ids:
            vertex_rows.setdefault(id1, len(vertex_rows))
            vertex_rows.setdefault(id2, len(vertex_rows))

    # Edges.
    rows = np.zeros((len(edge_ids), 2), dtype=np.int64)
    for k, (pair, number) in enumerate(zip(edge_ids, edge_lines)):
        for end, vertex_id in enumerate(pair):
            row = vertex_rows.get(vertex_id)
            if row is None:
                raise ValueError(
                    f"{_where(path, number)}: {fmt.edge} refers to vertex id {vertex_id}, "
                    f"which has no {fmt.vertex} line"
                )
            rows[k, end] = row
    measured = np.asarray(edge_numbers, dtype=np.float64).reshape(-1, fmt.pose_width)
    measurements = fmt.frames(path, measured, edge_lines)
    information = _edge_information(path, fmt, edge_information, edge_lines, default_information)

    is_fixed = np.zeros(len(vertex_rows), dtype=bool)
    for vertex_id, number in fixed:
        row = vertex_rows.get(vertex_id)
        if row is None:
            raise ValueError(
                f"{_where(path, number)}: FIX names vertex id {vertex_id}, which is in no "
                f"{fmt.vertex} line" + ("" if vertices.size else f" or {fmt.edge} line")
            )
        is_fixed[row] = True

    graph = PoseGraph(
        ids=np.fromiter(vertex_rows, dtype=np.int64, count=len(vertex_rows)),
        poses=poses,
        edges=rows,
        measurements=measurements,
        information=information,
        fixed=is_fixed,
    )
    text = _RotationText(fmt.kind, vertices[:, d:] if poses is not None else None, measured[:, d:])
    object.__setattr__(graph, "_rotation_text", text)
    return graph


def _id(path, number: int, field: str, what: str) -> int:
    value = _integer(path, number, field, what)
    if not -(2**63) <= value < 2**63:
        raise ValueError(f"{_where(path, number)}: {what} {value} does not fit in int64")
    return value


def _edge_information(path, fmt, entries, lines, default_information) -> np.ndarray:
    """(m, k, k) information matrices in jaxframes' tangent order (k = 6, or 3 for a planar
    graph), each checked positive definite."""
    k = fmt.tangent
    default = None
    if default_information is not None:
        default = np.asarray(default_information, dtype=np.float64)
        if default.shape != (k, k) or not np.array_equal(default, default.T):
            raise ValueError(
                f"default_information must be a symmetric ({k}, {k}) matrix, got shape "
                f"{default.shape}" + (" (not symmetric)" if default.shape == (k, k) else "")
            )
        if not _positive_definite(default[None])[0]:
            raise ValueError("default_information is not positive definite")
    rows, columns = fmt.information_index
    values = np.asarray(
        [np.zeros(len(rows)) if e is None else e for e in entries], dtype=np.float64
    ).reshape(-1, len(rows))
    M = np.zeros((len(values), k, k))
    M[:, rows, columns] = values
    M[:, columns, rows] = values
    bare = np.asarray([e is None for e in entries], dtype=bool)
    if default is not None and bare.any():
        M[bare] = default
    ok = _positive_definite(M)
    if not ok.all():
        j = int(np.argmin(ok))
        raise ValueError(
            f"{_where(path, lines[j])}: the information matrix of this {fmt.edge} is not "
            f"positive definite (its Cholesky factorisation fails), with its numbers taken as "
            f"the {fmt.information}"
        )
    return M


def _positive_definite(M: np.ndarray) -> np.ndarray:
    """(m,) bool: which of (m, k, k) symmetric matrices have a Cholesky factor."""
    try:
        np.linalg.cholesky(M)
        return np.ones(len(M), dtype=bool)
    except np.linalg.LinAlgError:  # one or more fail: find which
        ok = np.ones(len(M), dtype=bool)
        for k in range(len(M)):
            try:
                np.linalg.cholesky(M[k])
            except np.linalg.LinAlgError:
                ok[k] = False
        return ok


def _write_graph(path, graph: PoseGraph, formats: tuple[_GraphFormat, ...]) -> None:
    """Writes `graph` in the one of `formats` (one writer's) of its dimension."""
    fmt = next((f for f in formats if f.planar == graph.planar), None)
    if fmt is None:
        writer = "write_" + formats[0].name.removeprefix("read_")
        raise ValueError(
            f"{writer} writes {formats[0].graph_kind} pose graphs, got a "
            f"{'planar' if graph.planar else '3D'} one (measurements "
            f"{np.shape(graph.measurements)})"
        )
    ids = np.asarray(graph.ids)
    if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"graph.ids must be (n,) integers, got {ids.shape} {ids.dtype}")
    n = len(ids)
    if len(np.unique(ids)) != n:
        raise ValueError("graph.ids must be distinct")
    edges = np.asarray(graph.edges)
    if edges.ndim != 2 or edges.shape[1:] != (2,) or not np.issubdtype(edges.dtype, np.integer):
        raise ValueError(f"graph.edges must be (m, 2) integers, got {edges.shape} {edges.dtype}")
    if edges.size and (edges.min() < 0 or edges.max() >= n):
        raise ValueError(
            f"graph.edges must be row indices in [0, {n}), got {edges.min()} to {edges.max()}"
        )
    m, d, k = len(edges), fmt.translation_width, fmt.tangent
    Z = _host.float64_array(graph.measurements, "graph.measurements", (d + 1, d + 1))
    information = _host.float64_array(graph.information, "graph.information", (k, k))
    if Z.shape[0] != m or information.shape[0] != m:
        raise ValueError(
            f"graph.measurements and graph.information must have {m} rows to match graph.edges, "
            f"got {Z.shape} and {information.shape}"
        )
    asymmetric = ~np.all(information == np.swapaxes(information, -1, -2), axis=(-2, -1))
    if asymmetric.any():
        raise ValueError(
            f"graph.information[{int(np.argmax(asymmetric))}] is not symmetric (the file holds "
            "only the upper triangle)"
        )
    fixed = np.asarray(graph.fixed, dtype=bool)
    if fixed.shape != (n,):
        raise ValueError(f"graph.fixed must have shape ({n},), got {fixed.shape}")
    text = graph._rotation_text
    if text is not None and text.kind != fmt.kind:
        text = None

    lines: list[str] = []
    if graph.poses is not None:
        T = _host.float64_array(graph.poses, "graph.poses", (d + 1, d + 1))
        if T.shape[0] != n:
            raise ValueError(f"graph.poses must have shape ({n}, {d + 1}, {d + 1}), got {T.shape}")
        rotations = _rotations(fmt, T, text.vertices if text is not None else None)
        for vertex_id, t, r in zip(ids, T[:, :d, d], rotations):
            lines.append(" ".join([fmt.vertex, _text(vertex_id), *map(_text, (*t, *r))]))
    else:
        named = np.zeros(n, dtype=bool)
        named[edges.ravel()] = True
        if not named.all():
            raise ValueError(
                f"graph.poses is None and vertex id {ids[int(np.argmin(named))]} is in no edge: "
                "a file without vertex lines cannot hold it"
            )
    rows, columns = fmt.information_index
    numbers = information[:, rows, columns]
    rotations = _rotations(fmt, Z, text.edges if text is not None else None)
    for (i, j), t, r, u in zip(edges, Z[:, :d, d], rotations, numbers):
        values = " ".join(map(_text, (*t, *r, *u)))
        lines.append(f"{fmt.edge} {_text(ids[i])} {_text(ids[j])} {values}")
    # FIX last: GTSAM 4.3's load2D stops at a line of another tag with fewer than two numbers
    # (it reads two ids after any tag it does not know), and g2o fixes only known vertices.
    lines += [f"FIX {_text(vertex_id)}" for vertex_id in ids[fixed]]
    with open(path, "w", encoding="utf-8") as f:
        f.write("".join(line + "\n" for line in lines))


def _rotations(fmt: _GraphFormat, T: np.ndarray, read: np.ndarray | None) -> np.ndarray:
    """The rotation fields of (k, 4, 4) frames (or (k, 3, 3) planar ones): the numbers they
    were read from where those still give the rotation bit for bit, the canonical conversion
    of the matrix elsewhere."""
    d = fmt.translation_width
    R = T[:, :d, :d]
    rotations = fmt.from_matrix(R)
    if read is not None and read.shape == rotations.shape:
        R_read = fmt.to_matrix(read)
        same = np.all((R_read == R) & (np.signbit(R_read) == np.signbit(R)), axis=(-2, -1))
        rotations[same] = fmt.canonical(read[same])
    return rotations


def read_g2o(path: str | os.PathLike) -> PoseGraph:
    """Reads a 3D or planar pose graph in g2o's format (`VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`,
    or `VERTEX_SE2`, `EDGE_SE2`; `FIX`).

    Lines, one record each (g2o's types_slam3d and types_slam2d; GTSAM's `readG2o(path,
    is3D=True)` and `readG2o(path, is3D=False)`):

        VERTEX_SE3:QUAT id x y z qx qy qz qw
        EDGE_SE3:QUAT id1 id2 x y z qx qy qz qw I11 I12 ... I16 I22 ... I26 ... I66
        VERTEX_SE2 id x y theta
        EDGE_SE2 id1 id2 x y theta I11 I12 I13 I22 I23 I33
        FIX id [id ...]

    The first vertex or edge line decides the graph's kind: 3D tags give a 3D graph, planar
    tags a planar one (`PoseGraph.planar`), and a line of the other kind is an error. A vertex
    is `T_world_vertex`; an edge is the measured `T_id1_id2` and the entries of its
    information matrix's upper triangle, row by row, in g2o's order (translation, then
    rotation), which is jaxframes' `(v, omega)`, or `(v_x, v_y, theta)` in 2D: they are kept
    as they are. 3D quaternions are scalar last, and normalised (the rotation of `q / |q|`);
    planar angles are radians, `R = [[cos, -sin], [sin, cos]]`. `#` comment lines and blank
    lines are skipped.

    Conventions: the information is taken, as GTSAM takes it, for the residual
    `se3.log(inv(Z) @ inv(T_i) @ T_j)` in `(v, omega)` order (`se2.log(...)` in
    `(v_x, v_y, theta)` order, GTSAM's `Pose2` order, for a planar graph). GTSAM 4.3.0 moves
    every block of a 3D matrix to its order `(omega, v)`: `P M P^T`, the off-diagonal blocks
    included. Older GTSAM releases copied the off-diagonal blocks unmoved, which transposes
    them (reported in borglab/gtsam PR 1310): for a file whose off-diagonal blocks are not
    symmetric, they hold another matrix than this reader returns. g2o's own solver measures a
    3D edge's error by the residual pose's translation and its quaternion's vector part (g2o's
    `toVectorMQT`), about half the rotation vector, so that the same file weights rotation
    errors about 4 times less there than here and in GTSAM.

    Args:
      path: the file.

    Returns:
      A `PoseGraph`: `ids` in the order of the vertex lines (or of first mention by the edges
      when the file has no vertex lines, `poses` then `None`), `edges` as row indices,
      `information` in `(v, omega)` (or `(v_x, v_y, theta)`) order, `fixed` from the `FIX`
      lines.

    Raises:
      ValueError: naming the file and line for a line with the wrong number of fields, a
        non-number or non-finite number, a non-integer id, a vertex id that appears twice, an
        edge from a vertex to itself, an edge or `FIX` naming a vertex id without a vertex line
        (when the file has vertex lines), a quaternion of norm 0, an information matrix that
        is not positive definite (Cholesky), a planar line in a 3D file or a 3D line in a
        planar one, or any other tag (`VERTEX3`, `EDGE3` are read by `read_toro3d`, `VERTEX2`,
        `EDGE2` by `read_toro2d`; g2o's landmark and parameter tags are not pose-graph content
        of this kind).
    """
    return _read_graph(path, (_G2O, _G2O_2D))


def write_g2o(path: str | os.PathLike, graph: PoseGraph) -> None:
    """Writes a `PoseGraph` in g2o's format, floats in `repr` precision (see `read_g2o`).

    The vertex lines (only when `graph.poses` is not `None`), the edge lines with the upper
    triangle of each information matrix, row by row, in `(v, omega)` order (g2o's), then one
    `FIX id` line per fixed vertex; `VERTEX_SE2` and `EDGE_SE2` lines, the information in
    `(v_x, v_y, theta)` order, for a planar graph. (The `FIX` lines come last because GTSAM
    4.3's 2D loader reads nothing after a `FIX` line with a single id.) Quaternions are the
    canonical (`w >= 0`) unit quaternions of the rotations, angles `atan2(R[1, 0], R[0, 0])`
    in `(-pi, pi]`, except that a rotation that a reader read and that is still the same, bit
    for bit, is written with the file's own numbers (a quaternion's sign made canonical; an
    angle as it was, outside `(-pi, pi]` too): so `read_g2o(write_g2o(read_g2o(f)))` gives
    the same arrays as `read_g2o(f)`, and a second write the same bytes.

    Args:
      path: the file (overwritten).
      graph: the graph, 3D or planar; `poses` and `measurements` rigid.

    Raises:
      ValueError: for inconsistent shapes, repeated ids, edge indices out of range, an
        information matrix that is not exactly symmetric, or, when `poses` is `None`, an id
        that no edge names (a file without vertex lines cannot hold it).
    """
    _write_graph(path, graph, (_G2O, _G2O_2D))


def read_toro3d(
    path: str | os.PathLike, *, default_information: np.ndarray | None = None
) -> PoseGraph:
    """Reads a 3D pose graph in TORO's text format as GTSAM reads it (`VERTEX3`, `EDGE3`).

    Lines, one record each (TORO's `.graph` files; GTSAM's `load3D` and `readG2o(path,
    is3D=True)`, with the data sets `sphere2500.txt` and `sphere_smallnoise.graph`):

        VERTEX3 id x y z roll pitch yaw
        EDGE3 id1 id2 x y z roll pitch yaw I11 I12 ... I16 I22 ... I26 ... I66
        FIX id [id ...]

    Rotations are Euler angles in radians, `R = Rz(yaw) @ Ry(pitch) @ Rx(roll)` (GTSAM's
    `Rot3::Ypr(yaw, pitch, roll)` = `Rot3::RzRyRx(roll, pitch, yaw)`; `so3.from_euler(
    [roll, pitch, yaw], "xyz")`). A vertex is `T_world_vertex`, an edge the measured
    `T_id1_id2`. The 21 numbers are the upper triangle of the information matrix, row by
    row, taken as GTSAM's `load3D` takes them: in GTSAM's tangent order `(omega, v)`
    (rotation first), converted here to jaxframes' `(v, omega)` by `P M P^T`,
    `P = [3, 4, 5, 0, 1, 2]`. This is GTSAM's reading, which the optima it reports (such as
    sphere2500's) refer to; a file written for another solver's reading of the numbers
    (translation first, or for an Euler-angle error) means another matrix. `FIX` is g2o's
    tag, accepted here too so that fixed vertices survive a round trip. `#` comment lines and
    blank lines are skipped.

    Args:
      path: the file.
      default_information: optional (6, 6) symmetric positive definite information, in
        `(v, omega)` order, for `EDGE3` lines that end after the angles (as in
        `sphere_smallnoise.graph`); without it such a line is an error. (GTSAM's `load3D`
        reads no further than the first such line.)

    Returns:
      A `PoseGraph` (see `read_g2o`): `poses` `None` when the file has no `VERTEX3` lines,
      `ids` then in the order the edges name them; `information` in `(v, omega)` order.

    Raises:
      ValueError: naming the file and line for the errors listed in `read_g2o` (the tags
        `VERTEX_SE3:QUAT` and `EDGE_SE3:QUAT` are read by `read_g2o`, `VERTEX2` and `EDGE2`
        by `read_toro2d`), and for a `default_information` that is not a symmetric positive
        definite (6, 6) matrix.
    """
    return _read_graph(path, (_TORO,), default_information)


def write_toro3d(path: str | os.PathLike, graph: PoseGraph) -> None:
    """Writes a 3D `PoseGraph` in TORO's 3D format as GTSAM's `load3D` reads it (see
    `read_toro3d`), floats in `repr` precision.

    The `VERTEX3` lines (only when `graph.poses` is not `None`), the `EDGE3` lines, each with
    the upper triangle of its information matrix in GTSAM's order `(omega, v)`, then one
    `FIX id` line per fixed vertex (see `write_g2o`). Angles are `roll, pitch, yaw` of
    `R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`, pitch in `[-pi/2, pi/2]` (yaw 0 at gimbal lock),
    except that a rotation `read_toro3d` read and that is still the same, bit for bit, is
    written with the file's own angles, so a read -> write -> read cycle gives the same
    arrays and a second write the same bytes.

    Args:
      path: the file (overwritten).
      graph: the graph; `poses` and `measurements` rigid.

    Raises:
      ValueError: as `write_g2o`, and for a planar graph (`write_toro2d` writes those).
    """
    _write_graph(path, graph, (_TORO,))


def read_toro2d(
    path: str | os.PathLike, *, default_information: np.ndarray | None = None
) -> PoseGraph:
    """Reads a planar pose graph in TORO's 2D format as GTSAM's `load2D` reads it (`VERTEX2`,
    `EDGE2`).

    Lines, one record each (TORO's `.graph` files; GTSAM's `load2D`, with the data sets
    `w100.graph` and `w10000.graph`):

        VERTEX2 id x y theta
        EDGE2 id1 id2 x y theta I11 I12 I22 I33 I13 I23
        FIX id [id ...]
        EQUIV id1 id2

    A vertex is `T_world_vertex = [[R(theta), (x, y)], [0, 1]]`, angles in radians; an edge
    the measured `T_id1_id2` (GTSAM's `BetweenFactor<Pose2>`: the residual is
    `se2.log(inv(Z) @ inv(T_i) @ T_j)`, `(v_x, v_y, theta)`). Its six numbers are the
    information matrix over `(x, y, theta)` in TORO's order `inf_ff inf_fs inf_ss inf_rr
    inf_fr inf_sr` (forward, sideward, rotation), as GTSAM's `load2D(path,
    noiseFormat=NoiseFormatTORO)` reads them. `load2D`'s default, `NoiseFormatAUTO`, guesses
    instead: numbers that are zero but for I11, I22, I33 are read there as a covariance
    (`NoiseFormatGRAPH`), numbers zero but for the 1st, 4th and 6th as a covariance in g2o's
    order, anything else is refused; on the identity matrices of `w100.graph` and
    `w10000.graph` all these readings agree. A file of these tags with g2o's order of the
    numbers (GTSAM's `w100_30.g2o`, which `readG2o(path, is3D=False)` reads so) means another
    matrix here, and is refused where that one is not positive definite. `EQUIV` lines
    (TORO's merges of two nodes) are checked and skipped, as `load2D` skips them; the writers
    write none. `FIX` is g2o's tag, accepted as in `read_toro3d`. `#` comment lines and blank
    lines are skipped.

    Args:
      path: the file.
      default_information: optional (3, 3) symmetric positive definite information, in
        `(v_x, v_y, theta)` order, for `EDGE2` lines that end after the angle; without it such
        a line is an error.

    Returns:
      A planar `PoseGraph` (see `read_g2o`): (n, 3, 3) `poses`, `None` when the file has no
      `VERTEX2` lines (`ids` then in the order the edges name them), (m, 3, 3)
      `measurements` and `information` in `(v_x, v_y, theta)` order.

    Raises:
      ValueError: naming the file and line for the errors listed in `read_g2o` (the 3D tags
        `VERTEX3` and `EDGE3` are read by `read_toro3d`, the g2o tags by `read_g2o`), an
        `EQUIV` line without two integer ids, and for a `default_information` that is not a
        symmetric positive definite (3, 3) matrix.
    """
    return _read_graph(path, (_TORO_2D,), default_information)


def write_toro2d(path: str | os.PathLike, graph: PoseGraph) -> None:
    """Writes a planar `PoseGraph` in TORO's 2D format as GTSAM's `load2D` reads it (see
    `read_toro2d`), floats in `repr` precision.

    The `VERTEX2` lines (only when `graph.poses` is not `None`), the `EDGE2` lines, each with
    its information matrix in TORO's order `I11 I12 I22 I33 I13 I23`, then one `FIX id` line
    per fixed vertex (see `write_g2o`). Angles are `atan2(R[1, 0], R[0, 0])` in `(-pi, pi]`, except
    that a rotation that a reader read and that is still the same, bit for bit, is written
    with the file's own angle, so a read -> write -> read cycle gives the same arrays and a
    second write the same bytes.

    Args:
      path: the file (overwritten).
      graph: the planar graph; `poses` and `measurements` rigid.

    Raises:
      ValueError: as `write_g2o`, and for a 3D graph (`write_toro3d` writes those).
    """
    _write_graph(path, graph, (_TORO_2D,))
