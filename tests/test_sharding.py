"""Elementwise functions on inputs sharded over a 4-device mesh (`NamedSharding`).

The device count is fixed when JAX starts, so the check runs in a fresh Python process with
`XLA_FLAGS=--xla_force_host_platform_device_count=4` (`tests/_sharded_check.py`, which also
runs on its own and prints one line per function).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def test_sharded_results_match_unsharded_and_stay_split():
    script = Path(__file__).with_name("_sharded_check.py")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=600
    )
    lines = done.stdout.splitlines()
    assert done.returncode == 0, done.stdout + done.stderr
    # Every function was checked in both dtypes, and each line shows all three properties.
    assert len(lines) == 2 * 18, done.stdout
    for line in lines:
        assert "identical_per_shard=True" in line and "split_over_4=True" in line, line
