"""Tests of `jaxframes.io` on small files the tests write."""

from __future__ import annotations

import numpy as np
import pytest
from _samples import assert_close, rigid_frames
from scipy.spatial.transform import Rotation

from jaxframes import io


def test_tum_round_trip_is_exact_and_byte_stable(tmp_path):
    rng = np.random.default_rng(0)
    T = rigid_frames(rng, 50)
    t = 1.3e9 + np.cumsum(rng.uniform(0.01, 0.05, 50))
    first, second = tmp_path / "a.txt", tmp_path / "b.txt"
    io.write_tum(first, t, T)
    t_read, T_read = io.read_tum(first)
    np.testing.assert_array_equal(t_read, t)  # repr precision: the same bits
    assert_close(T_read, T, atol=1e-15)
    # A second write of what was read is byte-identical.
    io.write_tum(second, *io.read_tum(first, frames=False))
    assert first.read_bytes() == second.read_bytes()


def test_tum_matches_the_format_and_scipy(tmp_path):
    R = Rotation.from_rotvec([0.1, -0.2, 0.3])
    qx, qy, qz, qw = R.as_quat()  # SciPy: xyzw, as TUM
    path = tmp_path / "one.txt"
    path.write_text(f"# a comment\n\n1.5 1 2 3 {qx} {qy} {qz} {qw}\n")
    t, T = io.read_tum(path)
    assert t.tolist() == [1.5]
    assert_close(T[0, :3, :3], R.as_matrix(), atol=1e-15)
    assert_close(T[0, :3, 3], [1.0, 2.0, 3.0], atol=0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1 2 3 4 5 6 7\n", r"bad\.txt:2: expected 8 numbers, got 7"),
        ("1 2 3 4 5 6 7 x\n", r"bad\.txt:2: could not convert"),
        ("1 2 3 4 0 0 0 0\n", r"bad\.txt:2: the quaternion has norm 0"),
    ],
)
def test_tum_malformed_lines_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.txt"
    path.write_text("# header\n" + text)
    with pytest.raises(ValueError, match=message):
        io.read_tum(path)


def test_write_tum_checks_shapes(tmp_path):
    with pytest.raises(ValueError, match=r"\(3,\) and \(2, 4, 4\)"):
        io.write_tum(tmp_path / "x.txt", np.zeros(3), np.broadcast_to(np.eye(4), (2, 4, 4)))
