"""Trajectory files: TUM (`timestamp tx ty tz qx qy qz qw`).

Readers return NumPy float64 arrays (files are host data; pass them to jaxframes functions as
they are). Writers print floats with `repr` precision, so a written file reads back to the
same bits and a second write is byte-identical. A malformed line raises `ValueError` naming the
file and the line number; only comment lines (`#`) and blank lines are skipped.
"""

from __future__ import annotations

import os

import numpy as np

from . import _quaternion
from ._frames import _assemble

__all__ = ["read_tum", "write_tum"]


def _rows(path: str | os.PathLike, width: int) -> tuple[list[list[float]], list[int]]:
    """The numeric rows of a whitespace-separated file, with their 1-based line numbers."""
    rows, numbers = [], []
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.split()
            if len(fields) != width:
                raise ValueError(
                    f"{os.fspath(path)}:{number}: expected {width} numbers, got {len(fields)}: "
                    f"{text[:80]!r}"
                )
            try:
                rows.append([float(x) for x in fields])
            except ValueError as err:
                raise ValueError(f"{os.fspath(path)}:{number}: {err}: {text[:80]!r}") from None
            numbers.append(number)
    return rows, numbers


def read_tum(path: str | os.PathLike, *, frames: bool = True):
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
      ValueError: naming the file and line for a line without 8 numbers, a non-number, or a
        quaternion of zero or non-finite norm.
    """
    rows, numbers = _rows(path, 8)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    norms = np.linalg.norm(data[:, 4:], axis=-1)
    bad = ~(np.isfinite(norms) & (norms > 0))
    if np.any(bad):
        line = numbers[int(np.argmax(bad))]
        raise ValueError(f"{os.fspath(path)}:{line}: the quaternion has norm {norms[bad][0]}")
    if not frames:
        return data[:, 0], data[:, 1:4], data[:, [7, 4, 5, 6]]
    q_wxyz = data[:, [7, 4, 5, 6]] / norms[:, None]
    R = np.asarray(_quaternion.to_matrix(q_wxyz))
    return data[:, 0], np.asarray(_assemble(R, data[:, 1:4]))


def write_tum(path: str | os.PathLike, timestamps, T_world_body, quaternions_wxyz=None) -> None:
    """Writes a TUM trajectory (`timestamp tx ty tz qx qy qz qw`), floats in `repr` precision.

    Args:
      path: the file (overwritten).
      timestamps: (N,) seconds.
      T_world_body: (N, 4, 4) rigid frames (quaternions written with `w >= 0`), or (N, 3)
        positions when `quaternions_wxyz` is given.
      quaternions_wxyz: optional (N, 4) quaternions, written as given (see `read_tum`).
    """
    t = np.asarray(timestamps, dtype=np.float64)
    T = np.asarray(T_world_body, dtype=np.float64)
    if quaternions_wxyz is None:
        if t.ndim != 1 or T.shape != (len(t), 4, 4):
            raise ValueError(
                "timestamps (N,) and T_world_body (N, 4, 4) must match, got "
                f"{t.shape} and {T.shape}"
            )
        position, q = T[:, :3, 3], np.asarray(_quaternion.from_matrix(T[:, :3, :3]))
    else:
        position, q = T, np.asarray(quaternions_wxyz, dtype=np.float64)
        if t.ndim != 1 or position.shape != (len(t), 3) or q.shape != (len(t), 4):
            raise ValueError(
                "timestamps (N,), positions (N, 3) and quaternions_wxyz (N, 4) must match, got "
                f"{t.shape}, {position.shape} and {q.shape}"
            )
    rows = np.concatenate([t[:, None], position, q[:, 1:], q[:, :1]], axis=-1)
    with open(path, "w", encoding="utf-8") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for row in rows:
            f.write(" ".join(repr(float(x)) for x in row) + "\n")
