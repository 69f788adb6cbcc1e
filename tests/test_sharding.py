"""Elementwise functions and a bundle adjustment on inputs sharded over a 4-device mesh
(`NamedSharding`).

The device count is fixed when JAX starts, so the check runs in a fresh Python process with
`XLA_FLAGS=--xla_force_host_platform_device_count=4` (`tests/_sharded_check.py`, which also
runs on its own and prints one line per function; `tests/_sharded_bundle.py` for the bundle
adjustment).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _colmap import synthetic_model


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    """`script` (next to this file) in a fresh Python process, JAX's flags cleared."""
    path = Path(__file__).with_name(script)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    return subprocess.run(
        [sys.executable, str(path), *args], capture_output=True, text=True, env=env, timeout=600
    )


def test_sharded_results_match_unsharded_and_stay_split():
    done = _run("_sharded_check.py")
    lines = done.stdout.splitlines()
    assert done.returncode == 0, done.stdout + done.stderr
    # Every function was checked in both dtypes, and each line shows all three properties.
    assert len(lines) == 2 * 18, done.stdout
    for line in lines:
        assert "identical_per_shard=True" in line and "split_over_4=True" in line, line


@pytest.mark.parametrize("solver", ("schur", "schur_pcg"))
def test_sharded_bundle_adjustment_equals_unsharded(tmp_path, solver):
    pycolmap = pytest.importorskip("pycolmap")
    synthetic_model(pycolmap, tmp_path, images=8, points=200)
    done = _run("_sharded_bundle.py", str(tmp_path), solver)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout.splitlines()[-1])
    assert report["devices"] == 4 and report["observations"] == 1600 and report["ok"], report
    # The same optimum; the sums over observations add in another order on each device.
    assert abs(report["sharded_cost"] / report["reference_cost"] - 1) < 1e-12, report
    assert report["largest_difference"] < 1e-8, report
    # The optimised points stay split, and the devices' sums are combined by collectives.
    assert report["points_on_devices"] == 4 and report["points_shard_rows"] == 50, report
    assert report["collectives"].get("all-reduce", 0) > 0, report
