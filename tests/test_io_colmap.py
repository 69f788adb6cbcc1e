"""Tests of COLMAP's models in `jaxframes.io`: the text and binary files of cameras, images,
points3D, rigs and frames, and `read_colmap_model` / `write_colmap_model`, against pycolmap
(COLMAP's own readers and writers) on reconstructions that it synthesises and writes.

Everything here is host-side NumPy, so the suite passes alike with `JAXFRAMES_TEST_X64=0`.
"""

import dataclasses
import shutil
import struct

import numpy as np
import pycolmap
import pytest

from jaxframes import io

FILES = ("cameras", "images", "points3D", "rigs", "frames")
# Every camera model pycolmap knows, one per synthesised camera.
MODELS = [m for name, m in pycolmap.CameraModelId.__members__.items() if name != "INVALID"]


def synthesise(directory, seed=0):
    """A pycolmap reconstruction with 6 rigs of 3 cameras (one camera per model pycolmap
    knows, random parameters), 2 frames per rig, noisy keypoints (some without a 3D point),
    random colours and errors, written as binary (`directory/bin`) and text (`directory/txt`)
    models."""
    pycolmap.set_random_seed(seed)
    rng = np.random.default_rng(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = 6, 3, 2
    options.num_points3D, options.num_points2D_without_point3D = 40, 7
    reconstruction = pycolmap.synthesize_dataset(options)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev = 0.7
    pycolmap.synthesize_noise(noise, reconstruction)
    assert len(reconstruction.cameras) == len(MODELS)
    for model, camera_id in zip(MODELS, sorted(reconstruction.cameras)):
        camera = reconstruction.camera(camera_id)
        count = len(pycolmap.Camera.create_from_model_id(0, model, 1.0, 1, 1).params)
        camera.model = model
        camera.params = rng.uniform(-2.0, 900.0, count)
    for point3D_id in reconstruction.points3D:
        point = reconstruction.points3D[point3D_id]
        point.color = rng.integers(0, 256, 3).astype(np.uint8)
        point.error = float(rng.uniform(0.0, 2.0))
    for kind in ("bin", "txt"):
        (directory / kind).mkdir(parents=True)
    reconstruction.write_binary(str(directory / "bin"))
    reconstruction.write_text(str(directory / "txt"))
    return directory


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    return synthesise(tmp_path_factory.mktemp("colmap"))


def wxyz(rotation) -> np.ndarray:
    return rotation.quat[[3, 0, 1, 2]]  # pycolmap's quaternions are xyzw


def assert_equals_pycolmap(model: io.ColmapModel, reconstruction, rigs: bool = True):
    """Every camera, image, 3D point, rig and frame of `model` equals pycolmap's reading, bit
    for bit."""
    assert list(model.cameras) == sorted(reconstruction.cameras)
    for camera_id, camera in reconstruction.cameras.items():
        ours = model.cameras[camera_id]
        assert (ours.camera_id, ours.model) == (camera_id, camera.model.name)
        assert (ours.width, ours.height) == (camera.width, camera.height)
        assert ours.params.dtype == np.float64
        np.testing.assert_array_equal(ours.params, camera.params)
    assert sorted(model.images) == sorted(reconstruction.images)
    for image_id, image in reconstruction.images.items():
        ours = model.images[image_id]
        assert (ours.image_id, ours.name, ours.camera_id) == (image_id, image.name, image.camera_id)
        pose = image.cam_from_world()
        np.testing.assert_array_equal(ours.qvec, wxyz(pose.rotation))
        np.testing.assert_array_equal(ours.tvec, pose.translation)
        assert ours.xys.dtype == np.float64 and ours.point3D_ids.dtype == np.int64
        xys = np.array([p.xy for p in image.points2D]).reshape(-1, 2)
        np.testing.assert_array_equal(ours.xys, xys)
        ids = [p.point3D_id if p.has_point3D() else -1 for p in image.points2D]
        assert ours.point3D_ids.tolist() == ids
        assert -1 in ids and len(set(ids)) > 1  # both kinds of keypoints are tested
    assert list(model.points3D) == sorted(reconstruction.points3D)
    for point3D_id, point in reconstruction.points3D.items():
        ours = model.points3D[point3D_id]
        assert ours.point3D_id == point3D_id
        np.testing.assert_array_equal(ours.xyz, point.xyz)
        assert ours.rgb.tolist() == point.color.tolist() and ours.error == point.error
        track = [(e.image_id, e.point2D_idx) for e in point.track.elements]
        assert list(zip(ours.image_ids.tolist(), ours.point2D_idxs.tolist())) == track
    if not rigs:
        assert model.rigs is None and model.frames is None
        return
    assert model.rigs is not None and model.frames is not None
    assert sorted(model.rigs) == sorted(reconstruction.rigs)
    for rig_id, rig in reconstruction.rigs.items():
        ours = model.rigs[rig_id]
        ref = rig.ref_sensor_id
        assert ours.ref_sensor == ((ref.type.name, ref.id) if rig.num_sensors() else None)
        theirs = {(s.type.name, s.id): pose for s, pose in rig.non_ref_sensors.items()}
        assert [(s.sensor_type, s.sensor_id) for s in ours.sensors] == sorted(theirs)
        for sensor in ours.sensors:
            pose = theirs[sensor.sensor_type, sensor.sensor_id]
            if pose is None:
                assert sensor.qvec is None and sensor.tvec is None
            else:
                np.testing.assert_array_equal(sensor.qvec, wxyz(pose.rotation))
                np.testing.assert_array_equal(sensor.tvec, pose.translation)
    assert sorted(model.frames) == sorted(reconstruction.frames)
    for frame_id, frame in reconstruction.frames.items():
        ours = model.frames[frame_id]
        assert (ours.frame_id, ours.rig_id) == (frame_id, frame.rig_id)
        np.testing.assert_array_equal(ours.qvec, wxyz(frame.rig_from_world.rotation))
        np.testing.assert_array_equal(ours.tvec, frame.rig_from_world.translation)
        data = sorted((d.sensor_id.type.name, d.sensor_id.id, d.id) for d in frame.data_ids)
        assert list(ours.data_ids) == data


def assert_same_model(a: io.ColmapModel, b: io.ColmapModel):
    """Two models hold the same records, field by field and bit for bit, in the same order."""
    for part in FILES:
        x, y = getattr(a, part), getattr(b, part)
        assert (x is None) == (y is None), part
        assert list(x or {}) == list(y or {}), part
        for first, second in zip((x or {}).values(), (y or {}).values()):
            assert_same_record(first, second)


def assert_same_record(first, second):
    assert type(first) is type(second)
    for field in dataclasses.fields(first):
        u, v = getattr(first, field.name), getattr(second, field.name)
        if dataclasses.is_dataclass(u):
            assert_same_record(u, v)
        elif isinstance(u, tuple) and u and dataclasses.is_dataclass(u[0]):
            assert len(u) == len(v)
            for p, q in zip(u, v):
                assert_same_record(p, q)
        elif isinstance(u, np.ndarray):
            assert u.dtype == v.dtype, field.name
            np.testing.assert_array_equal(u, v)
        else:
            assert u == v, field.name


def test_the_model_table_is_pycolmaps():
    # Ids (those of cameras.bin) and parameter names of every model pycolmap knows.
    for model in MODELS:
        camera = pycolmap.Camera.create_from_model_id(0, model, 1.0, 1, 1)
        names = tuple(name.strip() for name in camera.params_info.split(","))
        assert io._COLMAP_MODEL_IDS[model.name] == int(model), model.name
        assert io._COLMAP_MODEL_PARAMS[model.name] == names, model.name
    assert len(io._COLMAP_MODELS) == len(MODELS)
    assert io._COLMAP_SENSOR_TYPES == {
        n: int(t) for n, t in pycolmap.SensorType.__members__.items()
    }


@pytest.mark.parametrize("kind", ("bin", "txt"))
def test_reads_what_pycolmap_writes(written, kind):
    model = io.read_colmap_model(written / kind)
    assert_equals_pycolmap(model, pycolmap.Reconstruction(str(written / kind)))
    # The single-file readers give the same records, in the same order.
    suffix = "_binary" if kind == "bin" else ""
    for part in FILES:
        alone = getattr(io, f"read_colmap_{part}{suffix}")(written / kind / f"{part}.{kind}")
        assert_same_model(dataclasses.replace(model, **{part: alone}), model)


def test_text_and_binary_hold_the_same_bits(written):
    # pycolmap writes text with 17 significant digits: the same float64 as its binary files.
    assert_same_model(io.read_colmap_model(written / "txt"), io.read_colmap_model(written / "bin"))


def test_binary_read_write_gives_pycolmaps_bytes(written, tmp_path):
    model = io.read_colmap_model(written / "bin")
    io.write_colmap_model(tmp_path / "out", model)
    for part in FILES:
        name = f"{part}.bin"
        assert (tmp_path / "out" / name).read_bytes() == (written / "bin" / name).read_bytes()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(
        f"{part}.bin" for part in FILES
    )


@pytest.mark.parametrize("binary", (True, False), ids=("bin", "txt"))
def test_pycolmap_reads_what_jaxframes_writes(written, tmp_path, binary):
    model = io.read_colmap_model(written / "bin")
    io.write_colmap_model(tmp_path, model, binary=binary)
    suffix = ".bin" if binary else ".txt"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(part + suffix for part in FILES)
    assert_equals_pycolmap(model, pycolmap.Reconstruction(str(tmp_path)))
    assert_same_model(io.read_colmap_model(tmp_path), model)


def test_text_round_trips_are_byte_stable(written, tmp_path):
    first, second = tmp_path / "1", tmp_path / "2"
    io.write_colmap_model(first, io.read_colmap_model(written / "txt"), binary=False)
    again = io.read_colmap_model(first)
    io.write_colmap_model(second, again, binary=False)
    for part in FILES:
        assert (first / f"{part}.txt").read_bytes() == (second / f"{part}.txt").read_bytes()
    assert_same_model(again, io.read_colmap_model(written / "bin"))


@pytest.mark.parametrize("kind", ("bin", "txt"))
def test_a_model_without_rigs_and_frames(written, tmp_path, kind):
    # COLMAP before 3.12 writes no rigs and frames; COLMAP reads such a model with one rig
    # per camera and one frame per image.
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    for part in ("cameras", "images", "points3D"):
        shutil.copy(written / kind / f"{part}.{kind}", legacy)
    model = io.read_colmap_model(legacy)
    assert model.rigs is None and model.frames is None
    assert_equals_pycolmap(model, pycolmap.Reconstruction(str(legacy)), rigs=False)
    io.write_colmap_model(tmp_path / "out", model, binary=kind == "bin")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(
        f"{part}.{kind}" for part in ("cameras", "images", "points3D")
    )
    for part in ("cameras", "images", "points3D"):
        if kind == "bin":
            name = f"{part}.bin"
            assert (tmp_path / "out" / name).read_bytes() == (legacy / name).read_bytes()
    assert_same_model(io.read_colmap_model(tmp_path / "out"), model)


def test_rig_sensors_without_a_pose_and_rigs_without_sensors(tmp_path):
    reconstruction = pycolmap.Reconstruction()
    for camera_id in (1, 2, 3):
        camera = pycolmap.Camera.create_from_model_id(
            camera_id, pycolmap.CameraModelId.PINHOLE, 500.0, 640, 480
        )
        reconstruction.add_camera(camera)
    rig = pycolmap.Rig(rig_id=4)
    rig.add_ref_sensor(pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=2))
    rig.add_sensor(pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=3), None)
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([0.1, -0.2, 0.3])), [1.0, 2.0, -3.5])
    rig.add_sensor(pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=1), pose)
    reconstruction.add_rig(rig)
    reconstruction.add_rig(pycolmap.Rig(rig_id=9))
    for kind in ("bin", "txt"):
        (tmp_path / kind).mkdir()
    reconstruction.write_binary(str(tmp_path / "bin"))
    reconstruction.write_text(str(tmp_path / "txt"))
    for kind in ("bin", "txt"):
        model = io.read_colmap_model(tmp_path / kind)
        assert model.rigs is not None and list(model.rigs) == [4, 9]
        four, nine = model.rigs.values()
        assert four.ref_sensor == ("CAMERA", 2) and nine.ref_sensor is None and nine.sensors == ()
        assert [(s.sensor_id, s.qvec is None) for s in four.sensors] == [(1, False), (3, True)]
        assert_equals_pycolmap(model, pycolmap.Reconstruction(str(tmp_path / kind)))
        for binary in (True, False):
            out = tmp_path / f"{kind}-{binary}"
            io.write_colmap_model(out, model, binary=binary)
            assert_equals_pycolmap(model, pycolmap.Reconstruction(str(out)))
            assert_same_model(io.read_colmap_model(out), model)
    io.write_colmap_model(tmp_path / "again", io.read_colmap_model(tmp_path / "bin"))
    for part in FILES:
        name = f"{part}.bin"
        assert (tmp_path / "again" / name).read_bytes() == (tmp_path / "bin" / name).read_bytes()


def test_image_names_keep_their_bytes(tmp_path):
    # COLMAP's names are bytes; a name that is not UTF-8 round-trips through surrogateescape.
    image = io.ColmapImage(
        7,
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        1,
        "dir/caf\udce9 1.png",
        np.zeros((0, 2)),
        np.zeros(0, np.int64),
    )
    io.write_colmap_images_binary(tmp_path / "images.bin", [image])
    assert b"dir/caf\xe9 1.png\x00" in (tmp_path / "images.bin").read_bytes()
    (back,) = io.read_colmap_images_binary(tmp_path / "images.bin").values()
    assert back.name == image.name and back.xys.shape == (0, 2)


@pytest.mark.parametrize("binary", (True, False), ids=("bin", "txt"))
def test_empty_tracks_and_images_without_keypoints(tmp_path, binary):
    # Records with nothing in them sit next to full ones (the binary points3D writer and
    # reader place records by their track lengths).
    camera = io.ColmapCamera(2, "SIMPLE_RADIAL", 64, 48, np.array([50.0, 32.5, 24.5, -0.01]))
    images = [
        io.ColmapImage(3, *POSE, 2, "empty.png", np.zeros((0, 2)), np.zeros(0, np.int64)),
        io.ColmapImage(1, *POSE, 2, "b.png", np.array([[1.5, 2.5], [3.0, 4.0]]), np.array([9, -1])),
    ]
    points = [
        io.ColmapPoint3D(
            4, np.array([0.1, 0.2, 3.0]), np.array([1, 2, 3]), 0.0, *[np.zeros(0)] * 2
        ),
        io.ColmapPoint3D(9, np.ones(3), np.array([255, 0, 7]), 0.25, np.array([1]), np.array([0])),
        io.ColmapPoint3D(5, -np.ones(3), np.zeros(3, np.int64), 1.0, *[np.zeros(0)] * 2),
    ]
    model = io.ColmapModel(
        {2: camera}, {i.image_id: i for i in images}, {p.point3D_id: p for p in points}
    )
    io.write_colmap_model(tmp_path / "a", model, binary=binary)
    back = io.read_colmap_model(tmp_path / "a")
    assert back.points3D[4].image_ids.shape == (0,) and back.images[3].xys.shape == (0, 2)
    assert_same_model(back, io.read_colmap_model(tmp_path / "a"))
    io.write_colmap_model(tmp_path / "b", back, binary=binary)
    for path in (tmp_path / "a").iterdir():
        assert (tmp_path / "b" / path.name).read_bytes() == path.read_bytes()
    reconstruction = pycolmap.Reconstruction(str(tmp_path / "a"))
    assert reconstruction.points3D[4].track.length() == 0
    assert len(reconstruction.images[3].points2D) == 0
    np.testing.assert_array_equal(reconstruction.points3D[5].xyz, -np.ones(3))
    io.write_colmap_model(tmp_path / "empty", io.ColmapModel({}, {}, {}), binary=binary)
    assert_same_model(io.read_colmap_model(tmp_path / "empty"), io.ColmapModel({}, {}, {}))


def test_a_directory_without_a_model(tmp_path):
    with pytest.raises(FileNotFoundError, match=rf"{tmp_path}: no COLMAP model here"):
        io.read_colmap_model(tmp_path)
    (tmp_path / "cameras.bin").write_bytes(struct.pack("<Q", 0))
    with pytest.raises(FileNotFoundError, match=r"images\.bin"):
        io.read_colmap_model(tmp_path)


# The layout of the synthesised files, to place the corruptions below: 18 cameras sorted by
# id (camera 1 is SIMPLE_PINHOLE, camera 18 EQUIRECTANGULAR with 2 parameters), images in
# pycolmap's order, each rig with 3 sensors (ref first), each frame with 3 data ids.
def _u64(value):
    return struct.pack("<Q", value)


def _set(data: bytes, offset: int, new: bytes) -> bytes:
    return data[:offset] + new + data[offset + len(new) :]


def _first_point_end(data: bytes) -> int:
    (length,) = struct.unpack_from("<Q", data, 8 + 43)
    return 8 + 51 + 8 * length


def _last_image_name(data: bytes, model: io.ColmapModel) -> tuple[int, io.ColmapImage]:
    last = list(model.images.values())[-1]
    return data.rindex(last.name.encode() + b"\0"), last


CORRUPTIONS = {
    "cameras: count beyond the file": (
        "cameras",
        lambda d, m: _u64(1000) + d[8:],
        lambda d, m: r"cameras\.bin:0: 1000 cameras need at least 24000 bytes, the file has",
    ),
    "cameras: unknown model id": (
        "cameras",
        lambda d, m: _set(d, 12, struct.pack("<i", 99)),
        lambda d, m: r"cameras\.bin:12: camera 1 has unknown model id 99; known: 0 to 17",
    ),
    "cameras: truncated": (
        "cameras",
        lambda d, m: d[:-3],
        lambda d, m: (
            rf"cameras\.bin:{len(d) - 16}: the file ends inside camera 18's "
            r"EQUIRECTANGULAR parameters \(16 bytes needed, 13 left\)"
        ),
    ),
    "cameras: trailing bytes": (
        "cameras",
        lambda d, m: d + b"\0" * 5,
        lambda d, m: rf"cameras\.bin:{len(d)}: 5 bytes after the 18 cameras",
    ),
    "cameras: repeated id": (
        "cameras",
        lambda d, m: _set(d, 8 + 24 + 24, struct.pack("<I", 1)),
        lambda d, m: r"cameras\.bin:56: CAMERA_ID 1 appears twice",
    ),
    "cameras: non-finite parameter": (
        "cameras",
        lambda d, m: _set(d, 8 + 24 + 8, struct.pack("<d", np.inf)),
        lambda d, m: r"cameras\.bin:32: non-finite number in \[.*inf",
    ),
    "images: count beyond the file": (
        "images",
        lambda d, m: _u64(10**9) + d[8:],
        lambda d, m: r"images\.bin:0: 1000000000 images need at least 73000000000 bytes",
    ),
    "images: a name without its NUL": (
        "images",
        lambda d, m: d[: _last_image_name(d, m)[0] + 3],
        lambda d, m: (
            rf"images\.bin:{_last_image_name(d, m)[0]}: the name of image "
            rf"{_last_image_name(d, m)[1].image_id} has no NUL terminator"
        ),
    ),
    "images: truncated keypoints": (
        "images",
        lambda d, m: d[:-5],
        lambda d, m: (
            rf"images\.bin:{len(d) - 24 * len(list(m.images.values())[-1].xys)}: the "
            rf"file ends inside image {list(m.images)[-1]}'s \d+ keypoints"
        ),
    ),
    "images: non-finite pose": (
        "images",
        lambda d, m: _set(d, 8 + 4 + 8 * 5, struct.pack("<d", np.nan)),
        lambda d, m: r"images\.bin:12: non-finite number in \[.*nan",
    ),
    "images: zero quaternion": (
        "images",
        lambda d, m: _set(d, 12, bytes(32)),
        lambda d, m: r"images\.bin:12: the quaternion has norm 0",
    ),
    "images: trailing bytes": (
        "images",
        lambda d, m: d + b"\1",
        lambda d, m: rf"images\.bin:{len(d)}: 1 bytes after the {len(m.images)} images",
    ),
    "points3D: count beyond the file": (
        "points3D",
        lambda d, m: _u64(2**40) + d[8:],
        lambda d, m: r"points3D\.bin:0: 1099511627776 3D points need at least",
    ),
    "points3D: truncated track": (
        "points3D",
        lambda d, m: d[:-4],
        lambda d, m: (
            rf"points3D\.bin:{len(d) - 8 * len(list(m.points3D.values())[-1].image_ids)}"
            rf": the file ends inside the track of 3D point {list(m.points3D)[-1]}"
        ),
    ),
    "points3D: truncated record": (
        "points3D",
        lambda d, m: _u64(2) + d[8 : _first_point_end(d) + 20],
        lambda d, m: (
            rf"points3D\.bin:{_first_point_end(d)}: the file ends inside a 3D point "
            r"\(51 bytes needed, 20 left\)"
        ),
    ),
    "points3D: repeated id": (
        "points3D",
        lambda d, m: _set(d, _first_point_end(d), _u64(list(m.points3D)[0])),
        lambda d, m: (
            rf"points3D\.bin:{_first_point_end(d)}: POINT3D_ID "
            rf"{list(m.points3D)[0]} appears twice"
        ),
    ),
    "points3D: an id beyond int64": (
        "points3D",
        lambda d, m: _set(d, 8, _u64(2**63)),
        lambda d, m: r"points3D\.bin:8: point3D_id 9223372036854775808 is above int64's range",
    ),
    "points3D: non-finite error": (
        "points3D",
        lambda d, m: _set(d, 8 + 35, struct.pack("<d", -np.inf)),
        lambda d, m: r"points3D\.bin:16: non-finite number in \[.*-inf",
    ),
    "points3D: trailing bytes": (
        "points3D",
        lambda d, m: d + bytes(8),
        lambda d, m: rf"points3D\.bin:{len(d)}: 8 bytes after the {len(m.points3D)} 3D points",
    ),
    "rigs: unknown sensor type": (
        "rigs",
        lambda d, m: _set(d, 16, struct.pack("<i", 7)),
        lambda d, m: (
            r"rigs\.bin:16: unknown sensor type 7; known: -1 \(INVALID\), 0 \(CAMERA\), 1 \(IMU\)"
        ),
    ),
    "rigs: has_pose other than 0 or 1": (
        "rigs",
        lambda d, m: _set(d, 32, b"\2"),
        lambda d, m: r"rigs\.bin:32: has_pose must be 0 or 1, got 2",
    ),
    "rigs: truncated": (
        "rigs",
        lambda d, m: _u64(1) + d[8:40],
        lambda d, m: r"rigs\.bin:33: the file ends inside rig 1's sensors \(56 bytes needed, 7",
    ),
    "rigs: count beyond the file": (
        "rigs",
        lambda d, m: _u64(1000) + d[8:],
        lambda d, m: r"rigs\.bin:0: 1000 rigs need at least 8000 bytes",
    ),
    "frames: unknown sensor type": (
        "frames",
        lambda d, m: _set(d, 8 + 68, struct.pack("<i", -5)),
        lambda d, m: r"frames\.bin:76: unknown sensor type -5",
    ),
    "frames: zero quaternion": (
        "frames",
        lambda d, m: _set(d, 16, bytes(32)),
        lambda d, m: r"frames\.bin:16: the quaternion has norm 0",
    ),
    "frames: truncated": (
        "frames",
        lambda d, m: d[:-1],
        lambda d, m: (
            rf"frames\.bin:{len(d) - 16}: the file ends inside frame "
            rf"{list(m.frames)[-1]}'s data ids \(16 bytes needed, 15 left\)"
        ),
    ),
    "frames: trailing bytes": (
        "frames",
        lambda d, m: d + bytes(3),
        lambda d, m: rf"frames\.bin:{len(d)}: 3 bytes after the 12 frames",
    ),
}


@pytest.mark.parametrize("case", CORRUPTIONS)
def test_corrupt_binary_files_name_the_file_and_offset(written, tmp_path, case):
    part, corrupt, message = CORRUPTIONS[case]
    shutil.copytree(written / "bin", tmp_path, dirs_exist_ok=True)
    model = io.read_colmap_model(written / "bin")
    data = (written / "bin" / f"{part}.bin").read_bytes()
    (tmp_path / f"{part}.bin").write_bytes(corrupt(data, model))
    with pytest.raises(ValueError, match=message(data, model)):
        io.read_colmap_model(tmp_path)


def _replace_first(records: dict, **changes) -> dict:
    records = dict(records)
    first = next(iter(records))
    records[first] = dataclasses.replace(records[first], **changes)
    return records


def _image(model):
    return next(iter(model.images.values()))


def _point(model):
    return next(iter(model.points3D.values()))


def _frame(model):
    return next(iter(model.frames.values()))


# Changes of a model that leave every file well formed but the parts inconsistent, and what
# the error says (`{kind}` is bin or txt).
INCONSISTENCIES = {
    "an image's camera is missing": (
        lambda m: {"images": _replace_first(m.images, camera_id=999)},
        lambda m: (
            rf"images\.{{kind}}: image {_image(m).image_id} has camera 999, which "
            r".*cameras\.{kind} does not have"
        ),
    ),
    "a keypoint's 3D point is missing": (
        lambda m: {
            "images": _replace_first(m.images, point3D_ids=np.r_[10**6, _image(m).point3D_ids[1:]])
        },
        lambda m: (
            rf"images\.{{kind}}: image {_image(m).image_id}'s keypoint 0 has 3D point "
            r"1000000, which .*points3D\.{kind} does not have"
        ),
    ),
    "a track's image is missing": (
        lambda m: {
            "points3D": _replace_first(m.points3D, image_ids=np.r_[77, _point(m).image_ids[1:]])
        },
        lambda m: (
            rf"points3D\.{{kind}}: point {_point(m).point3D_id}'s track element 0 has "
            r"image 77, which .*images\.{kind} does not have"
        ),
    ),
    "a track's keypoint is out of range": (
        lambda m: {
            "points3D": _replace_first(
                m.points3D, point2D_idxs=np.r_[_point(m).point2D_idxs[:-1], 5000]
            )
        },
        lambda m: (
            rf"points3D\.{{kind}}: point {_point(m).point3D_id}'s track element "
            rf"{len(_point(m).image_ids) - 1} has keypoint 5000 of image "
            rf"{_point(m).image_ids[-1]}, which has "
            rf"{len(m.images[_point(m).image_ids[-1]].xys)} keypoints"
        ),
    ),
    "a frame's rig is missing": (
        lambda m: {"frames": _replace_first(m.frames, rig_id=42)},
        lambda m: (
            rf"frames\.{{kind}}: frame {_frame(m).frame_id} has rig 42, which "
            r".*rigs\.{kind} does not have"
        ),
    ),
    "a frame's image is missing": (
        lambda m: {
            "frames": _replace_first(
                m.frames, data_ids=(("CAMERA", 1, 999), *_frame(m).data_ids[1:])
            )
        },
        lambda m: (
            rf"frames\.{{kind}}: frame {_frame(m).frame_id} has image 999, which "
            r".*images\.{kind} does not have"
        ),
    ),
    "an image in no frame": (
        lambda m: {"frames": _replace_first(m.frames, data_ids=_frame(m).data_ids[1:])},
        lambda m: (
            rf"images\.{{kind}}: image {_frame(m).data_ids[0][2]} is in no frame of "
            r".*frames\.{kind}"
        ),
    ),
    "a rig's camera is missing": (
        lambda m: {
            "rigs": _replace_first(m.rigs, ref_sensor=("CAMERA", 555)),
        },
        lambda m: (
            rf"rigs\.{{kind}}: rig {next(iter(m.rigs))} has camera 555, which "
            r".*cameras\.{kind} does not have"
        ),
    ),
}


@pytest.mark.parametrize("kind", ("bin", "txt"))
@pytest.mark.parametrize("case", INCONSISTENCIES)
def test_inconsistent_models_name_the_file_and_record(written, tmp_path, case, kind):
    change, message = INCONSISTENCIES[case]
    model = io.read_colmap_model(written / "bin")
    io.write_colmap_model(
        tmp_path, dataclasses.replace(model, **change(model)), binary=kind == "bin"
    )
    with pytest.raises(ValueError, match=message(model).format(kind=kind)):
        io.read_colmap_model(tmp_path)


POSE = (np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _camera(**changes):
    return dataclasses.replace(io.ColmapCamera(3, "PINHOLE", 640, 480, np.ones(4)), **changes)


def _image_record(**changes):
    image = io.ColmapImage(5, *POSE, 1, "a.png", np.zeros((2, 2)), np.array([-1, 4]))
    return dataclasses.replace(image, **changes)


def _point_record(**changes):
    point = io.ColmapPoint3D(8, np.zeros(3), np.array([1, 2, 3]), 0.5, np.array([1]), np.array([0]))
    return dataclasses.replace(point, **changes)


SENSOR = io.ColmapRigSensor("CAMERA", 2, *POSE)


@pytest.mark.parametrize(
    ("write", "record", "message"),
    [
        (
            io.write_colmap_cameras_binary,
            _camera(model="NEW"),
            r"camera 3: COLMAP's binary .*'NEW'",
        ),
        (
            io.write_colmap_cameras_binary,
            _camera(params=np.ones(3)),
            r"camera 3: camera model PINHOLE has 4 parameters \(fx, fy, cx, cy\), got 3",
        ),
        (
            io.write_colmap_cameras_binary,
            _camera(camera_id=-1),
            r"camera -1: \(-1, 1, 640, 480\) do not fit COLMAP's binary types \('<IiQQ'\)",
        ),
        (
            io.write_colmap_cameras_binary,
            _camera(width=-640),
            r"camera 3: \(3, 1, -640, 480\) do not fit",
        ),
        (io.write_colmap_images_binary, _image_record(name="a\0b"), r"image 5: the name .* NUL"),
        (
            io.write_colmap_images_binary,
            _image_record(point3D_ids=np.array([-2, 4])),
            r"image 5: point3D_ids must be -1 \(none\) or ids, got -2",
        ),
        (
            io.write_colmap_images_binary,
            _image_record(point3D_ids=np.array([4])),
            r"image 5: xys \(2, 2\) and point3D_ids \(1,\) must have the same length",
        ),
        (
            io.write_colmap_images_binary,
            _image_record(camera_id=2**32),
            r"image 5: .* do not fit COLMAP's binary types",
        ),
        (
            io.write_colmap_points3D_binary,
            _point_record(rgb=np.array([0, 256, 0])),
            r"point 8: R G B must be in \[0, 255\] in COLMAP's binary format, got 256",
        ),
        (
            io.write_colmap_points3D_binary,
            _point_record(point2D_idxs=np.array([-1])),
            r"point 8: point2D_idx must be in \[0, 4294967295\] .*got -1",
        ),
        (
            io.write_colmap_points3D_binary,
            _point_record(point3D_id=-3),
            r"point -3: point3D_id must be in \[0, 18446744073709551615\]",
        ),
        (
            io.write_colmap_points3D_binary,
            _point_record(image_ids=np.array([1, 2])),
            r"point 8: image_ids \(2,\) and point2D_idxs \(1,\) must have the same length",
        ),
        (
            io.write_colmap_rigs_binary,
            io.ColmapRig(1, None, (SENSOR,)),
            r"rig 1: a rig with sensors needs a ref_sensor",
        ),
        (
            io.write_colmap_rigs_binary,
            io.ColmapRig(1, ("LIDAR", 1), ()),
            r"rig 1: sensor type must be one of INVALID, CAMERA, IMU, got 'LIDAR'",
        ),
        (
            io.write_colmap_rigs_binary,
            io.ColmapRig(1, ("CAMERA", 1), (dataclasses.replace(SENSOR, tvec=None),)),
            r"sensor CAMERA 2: qvec and tvec must both be given or both be None",
        ),
        (
            io.write_colmap_frames_binary,
            io.ColmapFrame(3, 1, *POSE, (("CAMERA", 1, -1),)),
            r"frame 3: \(-1,\) do not fit COLMAP's binary types \('<Q'\)",
        ),
    ],
)
def test_binary_writers_refuse_what_the_format_cannot_hold(tmp_path, write, record, message):
    with pytest.raises(ValueError, match=message):
        write(tmp_path / "f.bin", [record])


@pytest.mark.parametrize(
    ("read", "text", "message"),
    [
        (io.read_colmap_rigs, "1 2 CAMERA 1\n", r"f:1: the line ends before SENSOR_TYPE"),
        (io.read_colmap_rigs, "1 1 LIDAR 1\n", r"f:1: REF_SENSOR_TYPE must be one of INVALID,"),
        (io.read_colmap_rigs, "1 2 CAMERA 1 CAMERA 2 3\n", r"f:1: HAS_POSE must be 0 or 1, got 3"),
        (io.read_colmap_rigs, "1 2 CAMERA 1 CAMERA 2 1 1 0 0\n", r"f:1: the line ends before SE"),
        (io.read_colmap_rigs, "1 2 CAMERA 1 CAMERA 2 1 0 0 0 0 0 0 0\n", r"f:1: the quaternion"),
        (io.read_colmap_rigs, "1 1 CAMERA 1 CAMERA\n", r"f:1: 1 fields after the end of the rec"),
        (io.read_colmap_rigs, "1 0\n1 0\n", r"f:2: RIG_ID 1 appears twice"),
        (io.read_colmap_rigs, "x 0\n", r"f:1: RIG_ID must be an integer, got 'x'"),
        (io.read_colmap_frames, "1 1 1 0 0 0 0 0 0 1 CAMERA 1\n", r"f:1: the line ends before DA"),
        (io.read_colmap_frames, "1 1 1 0 0 0 0 0 z 0\n", r"f:1: not a number: 'z'"),
        (io.read_colmap_frames, "1 1 1 0 0 0 0 0 0 0 7\n", r"f:1: 1 fields after the end"),
        (io.read_colmap_frames, "1 1 1 0 0 0 0 0 0 0\n" * 2, r"f:2: FRAME_ID 1 appears twice"),
    ],
)
def test_malformed_rig_and_frame_lines_name_file_and_line(tmp_path, read, text, message):
    path = tmp_path / "f"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read(path)


def test_new_models_have_their_parameter_count_in_text(tmp_path):
    # The models newer than COLMAP 3.8 are checked like the older ones.
    path = tmp_path / "cameras.txt"
    path.write_text("1 EUCM 640 480 1 2 3 4 5\n")
    with pytest.raises(ValueError, match=r"f?:1: camera model EUCM has 6 parameters \(fx, fy, cx"):
        io.read_colmap_cameras(path)
