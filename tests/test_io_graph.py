"""Tests of the pose-graph files of `jaxframes.io` (g2o and TORO / GTSAM, 3D and planar):
against GTSAM's own loaders on the data files it ships, GTSAM's `graph.error` for the meaning
of an edge and its information order, SciPy for the Euler angles, and exact read -> write ->
read cycles."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
from _samples import rigid_frames, rotation_matrices
from scipy.spatial.transform import Rotation

from jaxframes import io, se2, se3

# GTSAM's data files with 3D pose-graph content, by format (GTSAM 4.3's `gtsam/Data`).
G2O_FILES = [
    "pose3example.txt",
    "pose3example-grid.txt",
    "pose3example-offdiagonal.txt",
    "pose3example-offdiagonal-rewritten.txt",
    "pose3Localizationexample.txt",
    "simpleGraph10gradIter.txt",
    "toyExample.g2o",
    "Klaus3.g2o",
]
TORO_FILES = ["sphere2500.txt", "sphere2500_groundtruth.txt"]
# g2o files that mix pose vertices with landmarks and sensor offsets, which are not a pose
# graph: the reader must refuse them, naming the first other tag.
MIXED_FILES = {
    "edge_se3_trackxyz_example.g2o",
    "edge_se3_trackxyz_missing_vertex.g2o",
    "edge_se3_trackxyz_nonidentity_offset.g2o",
    "edge_se3_trackxyz_zero_range.g2o",
    "example_with_vertices.g2o",
    "known_landmark_localization_20.g2o",
    "known_landmark_localization_3.g2o",
}
SWAP = [3, 4, 5, 0, 1, 2]  # (omega, v) <-> (v, omega)

# GTSAM's data files with planar pose-graph content: g2o's VERTEX_SE2 / EDGE_SE2, read by
# read_g2o, and TORO's VERTEX2 / EDGE2, read by read_toro2d (their EQUIV lines skipped).
G2O_2D_FILES = [
    "pose2example.txt",
    "noisyToyGraph.txt",
    "optimizedNoisyToyGraph.txt",
    "orientationsNoisyToyGraph.txt",
]
TORO_2D_FILES = ["w100.graph", "w10000.graph"]
# Planar files that are not pose graphs of these formats, and the line and error that refuse
# them: landmarks (LANDMARK2, VERTEX_XY, BR, LANDMARK), GTSAM's ODOMETRY alias, an EDGE2 of
# another layout, and EDGE2 lines whose numbers are in g2o's order, which GTSAM's
# load2D(NoiseFormatTORO) refuses too.
REFUSED_2D_FILES = {
    "cityTrees_reduced_1k.g2o": (io.read_g2o, 1000, "unknown tag 'LANDMARK2'"),
    "victoriaPark_reduced_1k.g2o": (io.read_g2o, 1000, "unknown tag 'LANDMARK2'"),
    "goats_15.pyfg": (io.read_g2o, 1, "unknown tag 'VERTEX_XY'"),
    "goats_16.pyfg": (io.read_g2o, 1, "unknown tag 'VERTEX_XY'"),
    "example.graph": (io.read_toro2d, 190, "unknown tag 'BR'"),
    "victoria_park.txt": (io.read_toro2d, 1, "unknown tag 'ODOMETRY'"),
    "T1_city10000_04.txt": (io.read_toro2d, 1, r"EDGE2 needs .* \(11 fields after .*got 8"),
    "w20000.txt": (io.read_toro2d, 1, "the information matrix of this EDGE2 is not positive"),
    "w100_30.g2o": (io.read_toro2d, 31, "the information matrix of this EDGE2 is not positive"),
}

# Numbers float32 cannot hold (as in _round_trip.py): 1 + 1e-10, 16 significant digits, an
# underflow, a subnormal.
HARD = ["1.0000000001", "1234567.123456789", "1e-300", "-2.5e-17", "5e-324", "0.1"]


@pytest.fixture(scope="module")
def gtsam():
    return pytest.importorskip("gtsam")


def _data(gtsam, name: str) -> str:
    return gtsam.findExampleDataFile(name)


def _gtsam_information(factor) -> np.ndarray:
    """A factor's information matrix `R^T R`, a 6x6 one moved from GTSAM's (omega, v) to
    (v, omega) (GTSAM's Pose2 order (x, y, theta) is jaxframes')."""
    R = factor.noiseModel().R()
    return (R.T @ R)[SWAP][:, SWAP] if len(R) == 6 else R.T @ R


def _load_with_gtsam(gtsam, path, *, planar: bool = False, toro: bool = False):
    """GTSAM's reading of a file: `readG2o(path, is3D)` (= `load3D` in 3D), or for TORO's 2D
    format `load2D` with TORO's order of the information numbers."""
    if planar and toro:
        return gtsam.load2D(os.fspath(path), noiseFormat=gtsam.NoiseFormat.NoiseFormatTORO)
    return gtsam.readG2o(os.fspath(path), not planar)


def _compare_with_gtsam(gtsam, graph: io.PoseGraph, path, factors=None, *, toro=False) -> None:
    """Every vertex pose, edge pose and information matrix of `graph` against GTSAM's reading
    of `path` (`_load_with_gtsam`), to 1e-12 (relative for the information); with `factors`,
    only the poses of GTSAM's first `factors` edges."""
    factor_graph, values = _load_with_gtsam(gtsam, path, planar=graph.planar, toro=toro)
    if graph.poses is None:
        # load2D chains the odometry into poses where a file has none; load3D leaves them out.
        assert graph.planar or values.size() == 0
    else:
        assert sorted(values.keys()) == sorted(graph.ids.tolist())
        at = values.atPose2 if graph.planar else values.atPose3
        T = np.stack([at(vertex_id).matrix() for vertex_id in graph.ids.tolist()])
        np.testing.assert_allclose(graph.poses, T, rtol=0, atol=1e-12)
    count = len(graph.edges) if factors is None else factors
    assert factor_graph.size() == count
    keys, measured, information = [], [], []
    between = gtsam.BetweenFactorPose2 if graph.planar else gtsam.BetweenFactorPose3
    frame = 3 if graph.planar else 4
    for k in range(count):
        factor = factor_graph.at(k)
        assert isinstance(factor, between)
        keys.append(list(factor.keys()))
        measured.append(factor.measured().matrix())
        if factors is None:
            information.append(_gtsam_information(factor))
    np.testing.assert_array_equal(graph.ids[graph.edges[:count]], np.reshape(keys, (count, 2)))
    np.testing.assert_allclose(
        graph.measurements[:count],
        np.reshape(measured, (count, frame, frame)),
        rtol=0,
        atol=1e-12,
    )
    if factors is None:
        info = np.reshape(information, graph.information.shape)
        scale = np.abs(info).max(axis=(1, 2), keepdims=True)
        assert np.all(np.abs(graph.information - info) <= 1e-12 * scale)


def _check_graph_arrays(graph: io.PoseGraph, planar: bool = False) -> None:
    n, m = len(graph.ids), len(graph.edges)
    frame, tangent = (3, 3) if planar else (4, 6)
    assert graph.planar == planar
    assert graph.ids.dtype == graph.edges.dtype == np.int64
    assert graph.measurements.dtype == graph.information.dtype == np.float64
    assert graph.fixed.dtype == bool and graph.fixed.shape == (n,)
    assert graph.measurements.shape == (m, frame, frame)
    assert graph.information.shape == (m, tangent, tangent)
    np.testing.assert_array_equal(graph.information, np.swapaxes(graph.information, 1, 2))
    if graph.poses is not None:
        assert graph.poses.dtype == np.float64 and graph.poses.shape == (n, frame, frame)


@pytest.mark.parametrize("name", G2O_FILES + G2O_2D_FILES)
def test_read_g2o_matches_gtsam(gtsam, name):
    """3D files against `readG2o(path, is3D=True)`, planar ones against `is3D=False`."""
    path = _data(gtsam, name)
    graph = io.read_g2o(path)
    _check_graph_arrays(graph, planar=name in G2O_2D_FILES)
    assert graph.poses is not None and not graph.fixed.any()
    _compare_with_gtsam(gtsam, graph, path)


@pytest.mark.parametrize("name", TORO_2D_FILES)
def test_read_toro2d_matches_gtsam(gtsam, name):
    path = _data(gtsam, name)
    graph = io.read_toro2d(path)
    _check_graph_arrays(graph, planar=True)
    tags = [line.split()[0] for line in Path(path).read_text().splitlines()]
    assert graph.poses is not None and len(graph.ids) == tags.count("VERTEX2")
    assert len(graph.edges) == tags.count("EDGE2") and "EQUIV" in tags  # EQUIV skipped
    _compare_with_gtsam(gtsam, graph, path, toro=True)
    # The file's `1 0 1 1 0 0` is the identity in TORO's order I11 I12 I22 I33 I13 I23, and
    # so is it in load2D's default reading (NoiseFormatAUTO, which takes these numbers as a
    # covariance in that order).
    np.testing.assert_array_equal(
        graph.information, np.broadcast_to(np.eye(3), graph.information.shape)
    )
    factor_graph, _ = gtsam.load2D(path)
    for k in (0, factor_graph.size() - 1):
        np.testing.assert_array_equal(_gtsam_information(factor_graph.at(k)), np.eye(3))


@pytest.mark.parametrize("name", TORO_FILES)
def test_read_toro3d_matches_gtsam(gtsam, name):
    path = _data(gtsam, name)
    graph = io.read_toro3d(path)
    _check_graph_arrays(graph)
    # EDGE3 lines only: the ids as the edges name them, 0..2499 in this file.
    assert graph.poses is None
    assert graph.ids.tolist() == list(range(2500)) and graph.edges.shape == (4949, 2)
    # The file's diagonal `10 10 10 100 100 25` in GTSAM's (omega, v) order: rotation 10,
    # translation 100 100 25.
    np.testing.assert_array_equal(np.diag(graph.information[0]), [100, 100, 25, 10, 10, 10])
    _compare_with_gtsam(gtsam, graph, path)


def test_read_toro3d_sphere_smallnoise_against_gtsam(gtsam):
    """`sphere_smallnoise.graph`: 2200 VERTEX3 lines, then EDGE3 lines without information
    numbers. GTSAM reads every vertex, and stops at the first edge (its information matrix
    swallows the next line's tag), so its edges are compared as far as GTSAM reads them."""
    path = _data(gtsam, "sphere_smallnoise.graph")
    with pytest.raises(
        ValueError,
        match=r"sphere_smallnoise\.graph:2201: EDGE3 needs .*"
        r"got 8 \(pass default_information=",
    ):
        io.read_toro3d(path)
    information = np.diag([4.0, 4.0, 4.0, 9.0, 9.0, 9.0])
    graph = io.read_toro3d(path, default_information=information)
    _check_graph_arrays(graph)
    assert graph.poses is not None and graph.poses.shape == (2200, 4, 4)
    assert graph.edges.shape == (8647, 2)
    np.testing.assert_array_equal(graph.information, np.broadcast_to(information, (8647, 6, 6)))
    factor_graph, _ = gtsam.readG2o(path, True)
    _compare_with_gtsam(gtsam, graph, path, factors=factor_graph.size())


def _files_with_tags(folder: Path, tags: str) -> set[str]:
    """The names of the files in `folder` with a line that starts with one of `tags` (a regex
    alternation)."""
    pattern = re.compile(rf"^({tags})\s", re.MULTILINE)
    return {
        path.name
        for path in folder.iterdir()
        if path.is_file() and pattern.search(path.read_text(errors="replace"))
    }


def test_every_3d_data_file_of_gtsam_is_covered(gtsam):
    """Each file of GTSAM's data folder with 3D pose lines is read (and compared with GTSAM
    above) or refused, naming the first foreign tag and its line."""
    folder = Path(_data(gtsam, "sphere2500.txt")).parent
    found = _files_with_tags(folder, "VERTEX_SE3:QUAT|EDGE_SE3:QUAT|VERTEX3|EDGE3")
    assert found == set(G2O_FILES) | set(TORO_FILES) | {"sphere_smallnoise.graph"} | set(
        MIXED_FILES
    )
    for name in sorted(MIXED_FILES):
        lines = (folder / name).read_text().splitlines()
        line, tag = next(
            (k + 1, text.split()[0])
            for k, text in enumerate(lines)
            if text.split()[0] not in ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT")
        )
        message = rf"{re.escape(name)}:{line}: unknown tag '{tag}': read_g2o reads"
        with pytest.raises(ValueError, match=message):
            io.read_g2o(folder / name)


def test_every_planar_data_file_of_gtsam_is_covered(gtsam):
    """Each file of GTSAM's data folder with planar pose lines (the tags GTSAM's load2D reads
    as poses and edges) is read (and compared with GTSAM above) or refused, naming the line."""
    folder = Path(_data(gtsam, "w100.graph")).parent
    found = _files_with_tags(folder, "VERTEX_SE2|EDGE_SE2|VERTEX2|EDGE2|VERTEX|EDGE|ODOMETRY")
    assert found == set(G2O_2D_FILES) | set(TORO_2D_FILES) | set(REFUSED_2D_FILES)
    for name, (read, line, message) in sorted(REFUSED_2D_FILES.items()):
        with pytest.raises(ValueError, match=rf"{re.escape(name)}:{line}: {message}"):
            read(folder / name)
    for name in ("w20000.txt", "w100_30.g2o"):
        with pytest.raises(ValueError, match="not TORO matrix order"):
            _load_with_gtsam(gtsam, folder / name, planar=True, toro=True)


def _cost(graph: io.PoseGraph) -> float:
    """GTSAM's cost `0.5 sum_k r_k^T information_k r_k` with `r_k = log(Z^-1 T_i^-1 T_j)`
    (`se3.log`, or `se2.log` for a planar graph)."""
    T_i, T_j = graph.poses[graph.edges[:, 0]], graph.poses[graph.edges[:, 1]]
    E = np.linalg.inv(graph.measurements) @ np.linalg.inv(T_i) @ T_j
    r = np.asarray((se2 if graph.planar else se3).log(E))
    return 0.5 * float(np.einsum("ki,kij,kj->", r, graph.information, r))


def _planar_frames(theta, t) -> np.ndarray:
    """(k, 3, 3) SE(2) frames `[[R(theta), t], [0, 1]]` of (k,) angles and (k, 2) vectors."""
    c, s = np.cos(theta), np.sin(theta)
    T = np.zeros((len(c), 3, 3))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, :2, 2], T[:, 2, 2] = t, 1.0
    return T


def _random_graph(rng, n=12, m=30, *, with_poses=True, planar=False) -> io.PoseGraph:
    """A connected graph, 3D or planar, with random poses, measurements near the poses'
    relative poses, and dense SPD information matrices whose off-diagonal blocks are not
    symmetric (NumPy)."""
    if planar:
        poses = _planar_frames(rng.uniform(-np.pi, np.pi, n), rng.normal(scale=10, size=(n, 2)))
    else:
        poses = rigid_frames(rng, n)
    pairs = [(k, k + 1) for k in range(n - 1)]
    while len(pairs) < m:
        i, j = rng.choice(n, 2, replace=False)
        pairs.append((int(i), int(j)))
    edges = np.asarray(pairs, dtype=np.int64)
    if planar:
        noise = _planar_frames(rng.normal(scale=0.05, size=m), rng.normal(scale=0.05, size=(m, 2)))
    else:
        noise = rigid_frames(rng, m, "small", scale=0.05)
    measurements = np.linalg.inv(poses[edges[:, 0]]) @ poses[edges[:, 1]] @ noise
    k = 3 if planar else 6
    A = rng.normal(size=(m, k, k))
    information = A @ np.swapaxes(A, 1, 2) + k * np.eye(k)
    information = 0.5 * (information + np.swapaxes(information, 1, 2))
    # Ids out of order; the chain edges name rows 0, 1, ... first, as a reader orders them.
    ids = rng.permutation(np.arange(100, 100 + 3 * n, 3))
    return io.PoseGraph(
        ids=ids.astype(np.int64),
        poses=poses if with_poses else None,
        edges=edges,
        measurements=np.asarray(measurements),
        information=information,
    )


# The readers and writers of each kind of graph (3D, planar).
FORMATS = {
    False: [(io.read_g2o, io.write_g2o), (io.read_toro3d, io.write_toro3d)],
    True: [(io.read_g2o, io.write_g2o), (io.read_toro2d, io.write_toro2d)],
}
COST_FILES = {
    False: [("pose3example.txt", io.read_g2o), ("pose3example-grid.txt", io.read_g2o)]
    + [("Klaus3.g2o", io.read_g2o)],
    True: [("pose2example.txt", io.read_g2o), ("noisyToyGraph.txt", io.read_g2o)]
    + [("w100.graph", io.read_toro2d)],
}


@pytest.mark.float64("the residuals' se3.log and se2.log in float64")
@pytest.mark.parametrize("planar", [False, True])
def test_edge_meaning_and_information_order_give_gtsams_cost(gtsam, tmp_path, planar):
    """`0.5 sum r^T information r` with `r = log(Z^-1 T_i^-1 T_j)` in (v, omega) order
    ((v_x, v_y, theta) for a planar graph) is GTSAM's `graph.error` at the file's poses: for
    its data files and for a graph with dense information matrices (asymmetric off-diagonal
    blocks) that our writers wrote."""
    for name, read in COST_FILES[planar]:
        path = _data(gtsam, name)
        toro = read is not io.read_g2o
        factor_graph, values = _load_with_gtsam(gtsam, path, planar=planar, toro=toro)
        ours = read(path)
        assert ours.planar == planar and _cost(ours) > 1e-3
        np.testing.assert_allclose(_cost(ours), factor_graph.error(values), rtol=1e-12)
    graph = _random_graph(np.random.default_rng(1), planar=planar)
    for read, write in FORMATS[planar]:
        path = tmp_path / f"dense_{write.__name__}.txt"
        write(path, graph)
        toro = read is not io.read_g2o
        factor_graph, values = _load_with_gtsam(gtsam, path, planar=planar, toro=toro)
        ours = read(path)
        assert _cost(ours) > 0.1
        np.testing.assert_allclose(_cost(ours), factor_graph.error(values), rtol=1e-12)
        np.testing.assert_allclose(_cost(graph), factor_graph.error(values), rtol=1e-12)


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("with_poses", [True, False])
def test_writers_are_read_by_gtsam_as_written(gtsam, tmp_path, with_poses, planar):
    """What write_g2o and write_toro3d (write_toro2d) write, GTSAM reads as the same graph
    (FIX lines, which GTSAM skips, included)."""
    graph = _random_graph(np.random.default_rng(2), with_poses=with_poses, planar=planar)
    fixed = np.zeros(len(graph.ids), dtype=bool)
    fixed[[0, 3]] = True
    graph = io.PoseGraph(
        graph.ids, graph.poses, graph.edges, graph.measurements, graph.information, fixed
    )
    for read, write in FORMATS[planar]:
        path = tmp_path / f"{write.__name__}.txt"
        write(path, graph)
        _compare_with_gtsam(gtsam, graph, path, toro=read is not io.read_g2o)
        again = read(path)
        assert again.planar == planar
        np.testing.assert_array_equal(again.ids, graph.ids)
        np.testing.assert_array_equal(again.edges, graph.edges)
        np.testing.assert_array_equal(again.fixed, fixed)
        assert again.information.tobytes() == graph.information.tobytes()


def test_euler_angles_are_gtsams_ypr_and_scipys_xyz(gtsam, tmp_path):
    rng = np.random.default_rng(3)
    rpy = rng.uniform(-np.pi, np.pi, (20, 3)) * [1, 0.5, 1]
    lines = [f"VERTEX3 {k} 0 0 0 {r!r} {p!r} {y!r}" for k, (r, p, y) in enumerate(rpy.tolist())]
    path = tmp_path / "angles.graph"
    path.write_text("\n".join(lines) + "\n")
    graph = io.read_toro3d(path)
    assert graph.poses is not None
    for k, (r, p, y) in enumerate(rpy):
        np.testing.assert_allclose(
            graph.poses[k, :3, :3], gtsam.Rot3.Ypr(y, p, r).matrix(), rtol=0, atol=1e-15
        )
    expected = Rotation.from_euler("xyz", rpy).as_matrix()
    np.testing.assert_allclose(graph.poses[:, :3, :3], expected, rtol=0, atol=1e-15)


def test_written_angles_and_quaternions_of_new_rotations(tmp_path):
    """Rotations not read from a file (uniform, near identity, near pi, at and near gimbal
    lock) are written as angles with pitch in [-pi/2, pi/2] and canonical unit quaternions,
    and read back to within a few float64 eps."""
    rng = np.random.default_rng(4)
    R = [rotation_matrices(rng, 20, kind) for kind in ("uniform", "tiny", "near_pi")]
    near_lock = Rotation.from_euler(
        "xyz", [[0.3, np.pi / 2, -1.2], [0.3, -np.pi / 2, 2.0], [0.3, np.pi / 2 - 1e-9, 2.0]]
    ).as_matrix()
    # Exactly at gimbal lock: Rz(yaw) @ Ry(+-pi/2) @ Rx(roll), whose first column is (0, 0, -+1)
    # exactly (cos(pi/2) is not 0 in floating point, so near_lock is only near it).
    c, s = np.cos(0.7), np.sin(0.7)
    lock = [np.array([[0.0, s, c], [0.0, c, -s], [-1.0, 0.0, 0.0]])]
    lock.append(np.array([[0.0, -s, -c], [0.0, c, -s], [1.0, 0.0, 0.0]]))
    lock.append(Rotation.from_euler("z", 2.5).as_matrix() @ lock[0])
    R = np.concatenate(R + [near_lock, np.stack(lock)])
    n = len(R)
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3], poses[:, :3, 3], poses[:, 3, 3] = R, rng.normal(size=(n, 3)), 1.0
    graph = io.PoseGraph(
        ids=np.arange(n, dtype=np.int64),
        poses=poses,
        edges=np.zeros((0, 2), dtype=np.int64),
        measurements=np.zeros((0, 4, 4)),
        information=np.zeros((0, 6, 6)),
    )
    io.write_toro3d(tmp_path / "a.graph", graph)
    io.write_g2o(tmp_path / "a.g2o", graph)
    angles = np.loadtxt(tmp_path / "a.graph", usecols=(5, 6, 7))
    assert np.all(np.abs(angles[:, 1]) <= np.pi / 2)
    np.testing.assert_array_equal(
        angles[-3:, 1:], [[np.pi / 2, 0.0], [-np.pi / 2, 0.0], [np.pi / 2, 0.0]]
    )  # yaw 0 at gimbal lock
    q_xyzw = np.loadtxt(tmp_path / "a.g2o", usecols=(5, 6, 7, 8))
    assert np.all(q_xyzw[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q_xyzw, axis=1), 1.0, rtol=0, atol=1e-15)
    for read, name in ((io.read_toro3d, "a.graph"), (io.read_g2o, "a.g2o")):
        back = read(tmp_path / name)
        assert back.poses is not None
        assert back.poses[:, :3, 3].tobytes() == poses[:, :3, 3].tobytes()
        np.testing.assert_allclose(back.poses[:, :3, :3], R, rtol=0, atol=4e-15)


# --- Exact round trips ---------------------------------------------------------------------


def _hard_information(k: int) -> list[str]:
    """21 upper-triangular entries of an SPD matrix: diagonal >= 1, off-diagonal tiny, each
    number one that float32 cannot hold."""
    diagonal = ["1.0000000001", "1234567.123456789", "7.000000000000001"]
    entries = []
    for i in range(6):
        for j in range(i, 6):
            entries.append(diagonal[(i + k) % 3] if i == j else HARD[2 + (i + j + k) % 4])
    return entries


def _hard_files(folder: Path) -> dict[str, Path]:
    """A g2o and a TORO file (and edge-only versions) with the HARD numbers, non-unit and
    non-canonical quaternions, FIX lines, and ids out of order."""
    ids = [7, 3, 11]
    q = [
        ["0.1", "0.2", "-0.3", "1.0000000001"],
        ["1e-300", "0.3", "0.0", "-0.9"],  # w < 0: not canonical
        ["0.0", "-1.0000000001", "1e-300", "0.0"],  # a half-turn
    ]
    rpy = [
        ["0.1", "-0.2", "3.0000000001"],
        ["1e-300", "-1.5707963267948966", "0.5"],
        ["-2.5e-17", "0.7", "-3.141592653589793"],
    ]
    t = [HARD[0:3], HARD[3:6], ["1234567.123456789", "-0.0", "2.5"]]
    edges = [(7, 3), (3, 11), (11, 7), (7, 11)]
    g2o, toro = [], []
    for k, vertex_id in enumerate(ids):
        g2o.append(f"VERTEX_SE3:QUAT {vertex_id} {' '.join(t[k] + q[k])}")
        toro.append(f"VERTEX3 {vertex_id} {' '.join(t[k] + rpy[k])}")
    g2o_edges, toro_edges = [], []
    for k, (i, j) in enumerate(edges):
        info = " ".join(_hard_information(k))
        g2o_edges.append(f"EDGE_SE3:QUAT {i} {j} {' '.join(t[k % 3] + q[(k + 1) % 3])} {info}")
        toro_edges.append(f"EDGE3 {i} {j} {' '.join(t[k % 3] + rpy[(k + 1) % 3])} {info}")
    files = {
        "g2o": g2o + ["FIX 3"] + g2o_edges,
        "g2o_edges": g2o_edges + ["FIX 11"],
        "toro": toro + ["# a comment", "", "FIX 3 11"] + toro_edges,
        "toro_edges": toro_edges,
    }
    paths = {}
    for name, lines in files.items():
        paths[name] = folder / f"hard_{name}.txt"
        paths[name].write_text("\n".join(lines) + "\n")
    return paths


def _arrays(graph: io.PoseGraph) -> list[np.ndarray]:
    arrays = [graph.ids, graph.edges, graph.measurements, graph.information, graph.fixed]
    return arrays + ([] if graph.poses is None else [graph.poses])


def _check_stable(path: Path, read, write) -> None:
    """read -> write -> read: the same arrays, bit for bit; a second write: the same bytes."""
    first = read(path)
    again, third = path.with_name(path.name + ".again"), path.with_name(path.name + ".third")
    write(again, first)
    second = read(again)
    assert (first.poses is None) == (second.poses is None)
    for a, b in zip(_arrays(first), _arrays(second), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    write(third, second)
    assert third.read_bytes() == again.read_bytes()


def test_g2o_and_toro_round_trips_are_exact(tmp_path):
    paths = _hard_files(tmp_path)
    for name, path in paths.items():
        read, write = (
            (io.read_g2o, io.write_g2o)
            if name.startswith("g2o")
            else (io.read_toro3d, io.write_toro3d)
        )
        _check_stable(path, read, write)
    # The numbers as written: float64, every digit (float32 would lose all of them).
    graph = io.read_g2o(paths["g2o"])
    assert graph.poses is not None and graph.poses.dtype == np.float64
    assert graph.ids.tolist() == [7, 3, 11] and graph.fixed.tolist() == [False, True, False]
    assert graph.edges.tolist() == [[0, 1], [1, 2], [2, 0], [0, 2]]
    assert graph.poses[:, :3, 3].ravel().tolist() == [
        float(x) for x in HARD + ["1234567.123456789", "-0.0", "2.5"]
    ]
    M = np.zeros((6, 6))
    M[np.triu_indices(6)] = [float(x) for x in _hard_information(0)]
    M = np.triu(M) + np.triu(M, 1).T
    assert graph.information[0].tobytes() == M.tobytes()  # g2o's order is (v, omega)
    toro = io.read_toro3d(paths["toro"])
    assert toro.information[0].tobytes() == M[SWAP][:, SWAP].tobytes()  # GTSAM's (omega, v)
    assert toro.fixed.tolist() == [False, True, True]
    # The quaternions: SciPy's rotations of the normalised file quaternions (a float64 eps or
    # two apart: two rounding paths).
    q = np.asarray([[0.1, 0.2, -0.3, 1.0000000001], [1e-300, 0.3, 0.0, -0.9]])
    expected = Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True)).as_matrix()
    np.testing.assert_allclose(graph.poses[:2, :3, :3], expected, rtol=0, atol=5e-16)
    # Edge-only files: ids in the order the edges name them; FIX on such an id.
    edges_only = io.read_g2o(paths["g2o_edges"])
    assert edges_only.poses is None and edges_only.ids.tolist() == [7, 3, 11]
    assert edges_only.fixed.tolist() == [False, False, True]
    # The written file: vertex lines, edge lines, one FIX line (last), canonical quaternion
    # signs (w >= 0).
    io.write_g2o(tmp_path / "out.g2o", graph)
    lines = (tmp_path / "out.g2o").read_text().splitlines()
    assert [line.split()[0] for line in lines] == ["VERTEX_SE3:QUAT"] * 3 + [
        "EDGE_SE3:QUAT"
    ] * 4 + ["FIX"]
    # The file's numbers, negated where w < 0 or, for the half-turn, where the first non-zero
    # is: zeros become -0.0 with them, which keeps every bit of the matrix.
    assert lines[1] == "VERTEX_SE3:QUAT 3 -2.5e-17 5e-324 0.1 -1e-300 -0.3 -0.0 0.9"
    assert (
        lines[2] == "VERTEX_SE3:QUAT 11 1234567.123456789 -0.0 2.5 -0.0 1.0000000001 -1e-300 -0.0"
    )
    assert lines[3].startswith("EDGE_SE3:QUAT 7 3 1.0000000001 1234567.123456789 1e-300 ")


def test_a_changed_pose_is_written_from_its_matrix(tmp_path):
    """A rotation that no longer matches the file's numbers is written from the matrix."""
    path = _hard_files(tmp_path)["g2o"]
    graph = io.read_g2o(path)
    assert graph.poses is not None
    R_new = Rotation.from_rotvec([0.4, -0.1, 0.2]).as_matrix()
    graph.poses[1, :3, :3] = R_new
    io.write_g2o(tmp_path / "changed.g2o", graph)
    back = io.read_g2o(tmp_path / "changed.g2o")
    assert back.poses is not None
    np.testing.assert_allclose(back.poses[1, :3, :3], R_new, rtol=0, atol=1e-15)
    for row in (0, 2):
        assert back.poses[row].tobytes() == graph.poses[row].tobytes()
    words = (tmp_path / "changed.g2o").read_text().splitlines()[1].split()
    q_xyzw = Rotation.from_matrix(R_new).as_quat(canonical=True)  # SciPy's: an eps apart
    np.testing.assert_allclose([float(w) for w in words[5:]], q_xyzw, rtol=0, atol=3e-16)


# Each order's (row, column) of the six information numbers over (x, y, theta): g2o's
# row-major upper triangle, and TORO's `inf_ff inf_fs inf_ss inf_rr inf_fr inf_sr` (GTSAM's
# dataset.cpp, NoiseFormatTORO; checked against gtsam.load2D by the tests above).
G2O_2D_ORDER = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
TORO_2D_ORDER = [(0, 0), (0, 1), (1, 1), (2, 2), (0, 2), (1, 2)]
# Angles: outside (-pi, pi], at -pi, 1 + 1e-10 rad off 3, tiny, and a signed zero.
ANGLES = ["3.0000000001", "-3.141592653589793", "4.743682", "1e-300", "-0.0"]


def _hard_planar_information(k: int) -> dict[tuple[int, int], str]:
    """The upper triangle of a 3x3 SPD matrix by (row, column), as in `_hard_information`."""
    diagonal = ["1.0000000001", "1234567.123456789", "7.000000000000001"]
    return {
        (i, j): diagonal[(i + k) % 3] if i == j else HARD[2 + (i + j + k) % 4]
        for i in range(3)
        for j in range(i, 3)
    }


def _hard_planar_files(folder: Path) -> dict[str, Path]:
    """Planar g2o and TORO files (and edge-only versions) with the HARD numbers, the ANGLES,
    FIX and EQUIV lines, a comment, a blank line, and ids out of order."""
    ids = [7, 3, 11]
    t = [HARD[0:2], HARD[2:4], HARD[4:6]]
    edges = [(7, 3), (3, 11), (11, 7), (7, 11)]
    g2o = [f"VERTEX_SE2 {i} {' '.join(t[k] + [ANGLES[k]])}" for k, i in enumerate(ids)]
    toro = [f"VERTEX2 {i} {' '.join(t[k] + [ANGLES[k]])}" for k, i in enumerate(ids)]
    g2o_edges, toro_edges = [], []
    for k, (i, j) in enumerate(edges):
        pose = " ".join(t[k % 3] + [ANGLES[(k + 2) % 5]])
        info = _hard_planar_information(k)
        g2o_edges.append(f"EDGE_SE2 {i} {j} {pose} {' '.join(info[e] for e in G2O_2D_ORDER)}")
        toro_edges.append(f"EDGE2 {i} {j} {pose} {' '.join(info[e] for e in TORO_2D_ORDER)}")
    files = {
        "g2o2d": g2o + ["FIX 3"] + g2o_edges + ["FIX 11"],
        "g2o2d_edges": g2o_edges + ["FIX 11"],
        "toro2d": toro + ["# a comment", "", "FIX 3 11", "EQUIV 7 3"] + toro_edges,
        "toro2d_edges": toro_edges + ["EQUIV 3 11"],
    }
    paths = {}
    for name, lines in files.items():
        paths[name] = folder / f"hard_{name}.txt"
        paths[name].write_text("\n".join(lines) + "\n")
    return paths


def test_planar_round_trips_are_exact(tmp_path):
    paths = _hard_planar_files(tmp_path)
    for name, path in paths.items():
        read, write = (
            (io.read_g2o, io.write_g2o)
            if name.startswith("g2o")
            else (io.read_toro2d, io.write_toro2d)
        )
        _check_stable(path, read, write)
    graph = io.read_toro2d(paths["toro2d"])
    assert graph.planar and graph.poses is not None and graph.poses.dtype == np.float64
    assert graph.ids.tolist() == [7, 3, 11] and graph.fixed.tolist() == [False, True, True]
    assert graph.edges.tolist() == [[0, 1], [1, 2], [2, 0], [0, 2]]
    # Every digit of the file: translations, R(theta) by NumPy's cos and sin, information.
    assert graph.poses[:, :2, 2].ravel().tolist() == [float(x) for x in HARD]
    expected = _planar_frames([float(a) for a in ANGLES[:3]], graph.poses[:, :2, 2])
    assert graph.poses.tobytes() == expected.tobytes()
    M = np.zeros((3, 3))
    for (i, j), x in _hard_planar_information(0).items():
        M[i, j] = M[j, i] = float(x)
    assert graph.information[0].tobytes() == M.tobytes()
    g2o = io.read_g2o(paths["g2o2d"])  # the same matrices in g2o's order of the numbers
    for a, b in zip(_arrays(g2o), _arrays(graph), strict=True):
        assert a.shape == b.shape and a.tobytes() == b.tobytes()
    # The file's own angles, outside (-pi, pi] and -0.0 too, are written again, in the other
    # format as well; TORO's order of the information numbers is written back.
    io.write_g2o(tmp_path / "from_toro.g2o", graph)
    lines = (tmp_path / "from_toro.g2o").read_text().splitlines()
    assert [line.split()[0] for line in lines] == ["VERTEX_SE2"] * 3 + ["EDGE_SE2"] * 4 + [
        "FIX",
        "FIX",
    ]
    assert [line.split()[4] for line in lines[:3]] == ANGLES[:3]
    assert [line.split()[5] for line in lines[3:7]] == [ANGLES[(k + 2) % 5] for k in range(4)]
    again = io.read_g2o(tmp_path / "from_toro.g2o")
    for a, b in zip(_arrays(again), _arrays(graph), strict=True):
        assert a.tobytes() == b.tobytes()
    io.write_toro2d(tmp_path / "again.graph", graph)
    edge = (tmp_path / "again.graph").read_text().splitlines()[3].split()
    info = _hard_planar_information(0)
    assert edge[6:] == [info[e] for e in TORO_2D_ORDER]


def test_a_changed_planar_pose_is_written_from_its_matrix(tmp_path):
    """A rotation that no longer matches the file's angle is written as `atan2(R10, R00)`,
    in (-pi, pi]: a half-turn whose sine is -0.0 as pi, not -pi."""
    graph = io.read_g2o(_hard_planar_files(tmp_path)["g2o2d"])
    assert graph.poses is not None
    graph.poses[1, :2, :2] = _planar_frames([4.0], [[0.0, 0.0]])[0, :2, :2]
    graph.poses[2, :2, :2] = [[-1.0, 0.0], [-0.0, -1.0]]
    io.write_g2o(tmp_path / "changed.g2o", graph)
    words = [line.split() for line in (tmp_path / "changed.g2o").read_text().splitlines()]
    assert words[0][4] == ANGLES[0]  # unchanged
    assert float(words[1][4]) == pytest.approx(4.0 - 2 * np.pi, rel=0, abs=1e-15)
    assert float(words[2][4]) == np.pi
    back = io.read_g2o(tmp_path / "changed.g2o")
    assert back.poses is not None
    np.testing.assert_allclose(back.poses, graph.poses, rtol=0, atol=1e-15)
    assert back.poses[0].tobytes() == graph.poses[0].tobytes()


# --- Errors --------------------------------------------------------------------------------

VERTEX = "VERTEX_SE3:QUAT {} 0 0 0 0 0 0 1"
INFO = " ".join("1" if i == j else "0" for i in range(6) for j in range(i, 6))
EDGE = "EDGE_SE3:QUAT {} {} 1 0 0 0 0 0 1 " + INFO
VERTEX_2D = "VERTEX_SE2 {} 0 0 0"
EDGE_2D = "EDGE_SE2 {} {} 1 0 0 1 0 0 1 0 1"


@pytest.mark.parametrize(
    "lines, line, message",
    [
        (
            [VERTEX.format(0), "VERTEX_SE3:QUAT 1 0 0 0 0 0 1"],
            2,
            r"VERTEX_SE3:QUAT needs id x y z qx qy qz qw \(8 fields after the tag\), got 7",
        ),
        (
            [VERTEX.format(0), VERTEX.format(1), EDGE.format(0, 1) + " 5"],
            3,
            r"EDGE_SE3:QUAT needs id1 id2 x y z qx qy qz qw and the 21 upper-triangular "
            r"information entries \(30 fields after the tag\), got 31",
        ),
        ([VERTEX.format(0), "VERTEX_SE3:QUAT 1 0 x 0 0 0 0 1"], 2, r"not a number: 'x'"),
        (["VERTEX_SE3:QUAT 1 0 nan 0 0 0 0 1"], 1, r"non-finite number 'nan'"),
        (["VERTEX_SE3:QUAT 1.5 0 0 0 0 0 0 1"], 1, r"the vertex id must be an integer, got '1.5'"),
        (
            [VERTEX.format(0), VERTEX.format(1), EDGE.format(0, "b")],
            3,
            r"the second vertex id must be an integer, got 'b'",
        ),
        (
            [VERTEX.format(0), "", VERTEX.format(1), VERTEX.format(0)],
            4,
            r"vertex id 0 appears twice \(first on line 1\)",
        ),
        (
            [VERTEX.format(0), VERTEX.format(1), EDGE.format(0, 1), EDGE.format(1, 2)],
            4,
            r"EDGE_SE3:QUAT refers to vertex id 2, which has no VERTEX_SE3:QUAT line",
        ),
        (
            [EDGE.format(0, 1), VERTEX.format(0)],
            1,
            r"EDGE_SE3:QUAT refers to vertex id 1, which has no VERTEX_SE3:QUAT line",
        ),
        (
            [VERTEX.format(0), "FIX 0 4"],
            2,
            r"FIX names vertex id 4, which is in no VERTEX_SE3:QUAT line",
        ),
        (
            [EDGE.format(0, 1), "FIX 2"],
            2,
            r"FIX names vertex id 2, which is in no VERTEX_SE3:QUAT line or EDGE_SE3:QUAT line",
        ),
        (["FIX"], 1, r"FIX needs at least one vertex id"),
        ([VERTEX.format(0), "VERTEX_SE3:QUAT 1 0 0 0 0 0 0 0"], 2, r"the quaternion has norm 0"),
        (
            [VERTEX.format(0), VERTEX.format(1), "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 -0.0 " + INFO],
            3,
            r"the quaternion has norm 0",
        ),
        ([VERTEX.format(0), EDGE.format(0, 0)], 2, r"EDGE_SE3:QUAT from vertex 0 to itself"),
        (
            [
                VERTEX.format(0),
                VERTEX.format(1),
                EDGE.format(0, 1),
                EDGE.format(1, 0).replace(INFO, INFO[:-1] + "-1"),
            ],
            4,
            r"the information matrix of this EDGE_SE3:QUAT is not positive definite",
        ),
        (
            [VERTEX.format(0), "VERTEX_SE2 1 0 0 0"],
            2,
            r"a planar VERTEX_SE2 line in a 3D file \(line 1: VERTEX_SE3:QUAT\): read_g2o reads "
            "a 3D or a planar graph, not both",
        ),
        (
            [VERTEX.format(0), "EDGE3 0 1 0 0 0 0 0 0"],
            2,
            r"read_g2o reads VERTEX_SE3:QUAT, EDGE_SE3:QUAT, VERTEX_SE2, EDGE_SE2 and FIX lines, "
            r"got EDGE3 \(read by read_toro3d\)",
        ),
        # Planar files.
        (
            [VERTEX_2D.format(0), "VERTEX_SE2 1 0 0"],
            2,
            r"VERTEX_SE2 needs id x y theta \(4 fields after the tag\), got 3",
        ),
        (
            [VERTEX_2D.format(0), VERTEX_2D.format(1), EDGE_2D.format(0, 1) + " 5"],
            3,
            r"EDGE_SE2 needs id1 id2 x y theta and the 6 upper-triangular information entries "
            r"\(11 fields after the tag\), got 12",
        ),
        ([VERTEX_2D.format(0), "VERTEX_SE2 1 0 y 0"], 2, r"not a number: 'y'"),
        (["VERTEX_SE2 1 0 0 inf"], 1, r"non-finite number 'inf'"),
        (
            [VERTEX_2D.format(0), VERTEX_2D.format(1), "EDGE_SE2 0 1 1 0 0 1 0 0 1 2 1"],
            3,
            r"the information matrix of this EDGE_SE2 is not positive definite \(its Cholesky "
            r"factorisation fails\), with its numbers taken as the 6 upper-triangular",
        ),
        (
            [VERTEX_2D.format(0), VERTEX.format(1)],
            2,
            r"a 3D VERTEX_SE3:QUAT line in a planar file \(line 1: VERTEX_SE2\)",
        ),
        (
            ["FIX 0", EDGE_2D.format(0, 1), EDGE.format(1, 0)],
            3,
            r"a 3D EDGE_SE3:QUAT line in a planar file \(line 2: EDGE_SE2\)",
        ),
        (
            [VERTEX_2D.format(0), "EDGE2 0 1 0 0 0 1 0 1 1 0 0"],
            2,
            r"read_g2o reads .* got EDGE2 \(read by read_toro2d\)",
        ),
        ([VERTEX_2D.format(0), "LANDMARK2 0 1 0 0 1 0 1"], 2, r"unknown tag 'LANDMARK2'"),
        (
            [VERTEX_2D.format(0), VERTEX_2D.format(1), EDGE_2D.format(0, 2)],
            3,
            r"EDGE_SE2 refers to vertex id 2, which has no VERTEX_SE2 line",
        ),
        (
            [VERTEX_2D.format(5), VERTEX_2D.format(5)],
            2,
            r"vertex id 5 appears twice \(first on line 1\)",
        ),
        ([VERTEX_2D.format(0), EDGE_2D.format(0, 0)], 2, r"EDGE_SE2 from vertex 0 to itself"),
        (
            ["FIX 3", VERTEX_2D.format(0)],
            1,
            r"FIX names vertex id 3, which is in no VERTEX_SE2 line",
        ),
    ],
)
def test_read_g2o_errors_name_the_file_and_line(tmp_path, lines, line, message):
    _check_error(io.read_g2o, tmp_path / "bad.g2o", lines, line, message)


def _check_error(read, path: Path, lines: list[str], line: int, message: str) -> None:
    """`read` of a file of `lines` raises a ValueError `file:line: message`."""
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=rf"{re.escape(path.name)}:{line}: {message}"):
        read(path)


def _toro_info(diagonal) -> str:
    return " ".join(str(diagonal[i]) if i == j else "0" for i in range(6) for j in range(i, 6))


@pytest.mark.parametrize(
    "lines, line, message",
    [
        (
            ["VERTEX3 0 0 0 0 0 0"],
            1,
            r"VERTEX3 needs id x y z roll pitch yaw \(7 fields after the tag\), got 6",
        ),
        (
            ["EDGE3 0 1 0 0 0 0 0 0 " + _toro_info([1] * 5 + [-1])],
            1,
            r"the information matrix of this EDGE3 is not positive definite",
        ),
        (
            ["VERTEX3 0 0 0 0 0 0 0", "VERTEX3 0 0 0 0 0 0 0"],
            2,
            r"vertex id 0 appears twice \(first on line 1\)",
        ),
        (
            ["VERTEX3 0 0 0 0 0 0 0", "EDGE3 0 1 0 0 0 0 0 0 " + _toro_info([1] * 6)],
            2,
            r"EDGE3 refers to vertex id 1, which has no VERTEX3 line",
        ),
        (
            ["VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1"],
            1,
            r"read_toro3d reads VERTEX3, EDGE3 and FIX lines, got VERTEX_SE3:QUAT \(read by "
            r"read_g2o\)",
        ),
        (
            ["EDGE2 0 1 0 0 0"],
            1,
            r"read_toro3d reads VERTEX3, EDGE3 and FIX lines, got EDGE2 \(read by read_toro2d\)",
        ),
        (["EQUIV 0 1"], 1, r"unknown tag 'EQUIV'"),
        (["EDGE3 0 1 0 0 0 0 0 inf " + _toro_info([1] * 6)], 1, r"non-finite number 'inf'"),
        (
            ["EDGE3 99999999999999999999 1 0 0 0 0 0 0 " + _toro_info([1] * 6)],
            1,
            r"the first vertex id 99999999999999999999 does not fit in int64",
        ),
    ],
)
def test_read_toro3d_errors_name_the_file_and_line(tmp_path, lines, line, message):
    _check_error(io.read_toro3d, tmp_path / "bad.graph", lines, line, message)


TORO_2D_LINES = [
    (["VERTEX2 0 0 0"], 1, r"VERTEX2 needs id x y theta \(4 fields after the tag\), got 3"),
    (
        ["EDGE2 0 1 0 0 0 1 0 1 1 0"],
        1,
        r"EDGE2 needs id1 id2 x y theta and the 6 information entries I11 I12 I22 I33 I13 I23 "
        r"\(11 fields after the tag\), got 10: 'EDGE2",
    ),
    (
        ["EDGE2 0 1 0 0 0 1 0 0 1 0 1"],  # the identity in g2o's order
        1,
        r"the information matrix of this EDGE2 is not positive definite \(its Cholesky "
        r"factorisation fails\), with its numbers taken as the 6 information entries "
        r"I11 I12 I22 I33 I13 I23",
    ),
    (
        ["VERTEX2 0 0 0 0", "VERTEX3 1 0 0 0 0 0 0"],
        2,
        r"read_toro2d reads VERTEX2, EDGE2, FIX and EQUIV lines, got VERTEX3 \(read by "
        r"read_toro3d\)",
    ),
    (
        ["EDGE3 0 1 0 0 0 0 0 0 " + _toro_info([1] * 6)],
        1,
        r"read_toro2d reads .* got EDGE3 \(read by read_toro3d\)",
    ),
    (["VERTEX_SE2 0 0 0 0"], 1, r"read_toro2d reads .* got VERTEX_SE2 \(read by read_g2o\)"),
    (
        ["VERTEX2 0 0 0 0", "EDGE2 0 1 1 0 0 1 0 1 1 0 0"],
        2,
        r"EDGE2 refers to vertex id 1, which has no VERTEX2 line",
    ),
    (["VERTEX2 4 0 0 0", "VERTEX2 4 1 0 0"], 2, r"vertex id 4 appears twice \(first on line 1\)"),
    (["EDGE2 3 3 1 0 0 1 0 1 1 0 0"], 1, r"EDGE2 from vertex 3 to itself"),
    (["EDGE2 0 1 0 x 0 1 0 1 1 0 0"], 1, r"not a number: 'x'"),
    (["EQUIV 1"], 1, r"EQUIV needs two vertex ids, got 'EQUIV 1'"),
    (["EQUIV 1 b"], 1, r"the EQUIV vertex id must be an integer, got 'b'"),
    (
        ["BR 0 144 0.18 9.1 0.03 0.1"],
        1,
        r"unknown tag 'BR': read_toro2d reads VERTEX2, EDGE2, FIX and EQUIV lines",
    ),
    (["VERTEX2 0 0 0 0", "FIX 0 9"], 2, r"FIX names vertex id 9, which is in no VERTEX2 line"),
]


@pytest.mark.parametrize("lines, line, message", TORO_2D_LINES)
def test_read_toro2d_errors_name_the_file_and_line(tmp_path, lines, line, message):
    _check_error(io.read_toro2d, tmp_path / "bad.graph", lines, line, message)


@pytest.mark.parametrize(
    "read, bare, with_two",
    [
        (io.read_toro3d, "EDGE3 0 1 0 0 0 0 0 0", _toro_info([2] * 6)),
        (io.read_toro2d, "EDGE2 0 1 0 0 0", "2 0 2 2 0 0"),
    ],
)
def test_read_toro_default_information_is_checked(tmp_path, read, bare, with_two):
    k = 6 if read is io.read_toro3d else 3
    path = tmp_path / "bare.graph"
    path.write_text(bare + "\n")
    with pytest.raises(
        ValueError, match=rf"bare\.graph:1: {bare[:5]} needs .* got {len(bare.split()) - 1} \(pass "
    ):
        read(path)
    with pytest.raises(
        ValueError,
        match=rf"default_information must be a symmetric \({k}, {k}\) "
        r"matrix, got shape \(2, 2\)",
    ):
        read(path, default_information=np.eye(2))
    asymmetric = np.eye(k)
    asymmetric[0, 1] = 0.1
    with pytest.raises(ValueError, match=rf"got shape \({k}, {k}\) \(not symmetric\)"):
        read(path, default_information=asymmetric)
    with pytest.raises(ValueError, match=r"default_information is not positive definite"):
        read(path, default_information=-np.eye(k))
    graph = read(path, default_information=3 * np.eye(k))
    np.testing.assert_array_equal(graph.information, [3 * np.eye(k)])
    # With information numbers, default_information is not used.
    path.write_text(f"{bare} {with_two}\n")
    graph = read(path, default_information=np.eye(k))
    np.testing.assert_array_equal(graph.information[0], 2 * np.eye(k))


def test_writers_and_pose_graph_check_their_input(tmp_path):
    graph = _random_graph(np.random.default_rng(5), n=4, m=5)
    path = tmp_path / "x.g2o"

    def replace(**changes):
        fields = dict(
            ids=graph.ids,
            poses=graph.poses,
            edges=graph.edges,
            measurements=graph.measurements,
            information=graph.information,
        )
        return io.PoseGraph(**{**fields, **changes})

    with pytest.raises(
        ValueError,
        match=r"PoseGraph.poses must have shape \(4, 4, 4\) for 4 "
        r"vertices and 5 edges, got \(3, 4, 4\)",
    ):
        replace(poses=graph.poses[:3])
    with pytest.raises(ValueError, match=r"PoseGraph.information must have shape \(5, 6, 6\)"):
        replace(information=graph.information[:, :3])
    with pytest.raises(ValueError, match=r"ids must have shape \(n,\), got \(2, 2\)"):
        replace(ids=graph.ids.reshape(2, 2))
    info = graph.information.copy()
    info[2, 0, 5] += 1e-9
    with pytest.raises(ValueError, match=r"graph.information\[2\] is not symmetric"):
        io.write_g2o(path, replace(information=info))
    with pytest.raises(
        ValueError,
        match=r"graph.edges must be row indices in \[0, 4\), got 0 "
        r"to 4",
    ):
        io.write_toro3d(path, replace(edges=np.where(graph.edges == 3, 4, graph.edges)))
    with pytest.raises(ValueError, match=r"graph.ids must be distinct"):
        io.write_g2o(path, replace(ids=np.array([1, 2, 1, 3])))
    lonely = replace(poses=None, edges=np.array([[0, 1], [1, 2], [2, 0], [0, 2], [1, 0]]))
    with pytest.raises(
        ValueError,
        match=rf"vertex id {graph.ids[3]} is in no edge: a file "
        "without vertex lines cannot hold it",
    ):
        io.write_g2o(path, lonely)


def test_planar_graphs_and_their_writers_check_their_input(tmp_path):
    """A planar PoseGraph checks the planar shapes, a 3D one the 3D shapes, and each says
    which it expected; the TORO writers write only their dimension."""
    graph = _random_graph(np.random.default_rng(6), n=4, m=5, planar=True)
    three_d = _random_graph(np.random.default_rng(6), n=4, m=5)
    fields = dict(
        ids=graph.ids,
        poses=graph.poses,
        edges=graph.edges,
        measurements=graph.measurements,
        information=graph.information,
    )
    with pytest.raises(
        ValueError,
        match=r"PoseGraph.poses must have shape \(4, 3, 3\) for 4 vertices and 5 edges, got "
        r"\(4, 4, 4\) \(a planar graph, as its \(m, 3, 3\) measurements say\)",
    ):
        io.PoseGraph(**{**fields, "poses": three_d.poses})
    with pytest.raises(
        ValueError,
        match=r"PoseGraph.information must have shape \(5, 3, 3\) .* got \(5, 6, 6\) \(a planar",
    ):
        io.PoseGraph(**{**fields, "information": three_d.information})
    with pytest.raises(
        ValueError,
        match=r"PoseGraph.poses must have shape \(4, 4, 4\) .* got \(4, 3, 3\) \(a 3D graph, as "
        r"its measurements are not \(m, 3, 3\); a planar graph has \(n, 3, 3\) poses",
    ):
        io.PoseGraph(
            **{**fields, "measurements": three_d.measurements, "information": three_d.information}
        )
    path = tmp_path / "x.graph"
    with pytest.raises(
        ValueError,
        match=r"write_toro3d writes 3D pose graphs, got a planar one \(measurements "
        r"\(5, 3, 3\)\)",
    ):
        io.write_toro3d(path, graph)
    with pytest.raises(ValueError, match=r"write_toro2d writes planar pose graphs, got a 3D one"):
        io.write_toro2d(path, three_d)
    info = graph.information.copy()
    info[2, 0, 2] += 1e-9
    with pytest.raises(ValueError, match=r"graph.information\[2\] is not symmetric"):
        io.write_toro2d(path, io.PoseGraph(**{**fields, "information": info}))
    assert not path.exists()
