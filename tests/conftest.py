"""Test configuration: float64 and strict promotion, as diffrax and optimistix run theirs.

Strict promotion makes any silent rank or dtype promotion inside jaxframes an error, so the
suite checks that the library never relies on one. Float32 behaviour is tested explicitly by
passing float32 arrays (the output dtype must follow the input dtype).

`JAXFRAMES_TEST_X64=0` leaves float64 off, JAX's default, so that a second pass shows that
host-side code (files, conversions to NumPy, the trajectory command line) never depends on the
flag; `.ci/run` lists the test files of that pass.
A test that compares JAX results in float64 and so has no meaning without the flag is marked
`@pytest.mark.float64(reason)`, and that pass skips it with the reason.
"""

import os

import jax
import pytest

X64 = os.environ.get("JAXFRAMES_TEST_X64", "1") != "0"

if X64:
    jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "float64(reason): compares JAX results in float64; skipped with JAXFRAMES_TEST_X64=0",
    )


# The slowest files (worker-seconds, `pytest --durations=0`), scheduled first: with
# `--dist loadfile` a slow file collected last would run alone at the end.
SLOW_FIRST = (
    "test_public_jit.py",
    "test_uncertain.py",
    "test_trajectory.py",
    "test_camera_models.py",
    "test_ransac.py",
    "test_bundle.py",
    "test_se3.py",
    "test_lsq.py",
    "test_sim3.py",
    "test_so3.py",
    "test_xla_cpu.py",
    "test_pose.py",
    "test_optim_manifold.py",
    "test_frames.py",
)


def pytest_collection_modifyitems(config, items):
    def rank(item):
        name = item.path.name
        return SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)

    items.sort(key=rank)  # stable: the order within a file is kept
    if X64:
        return
    for item in items:
        marker = item.get_closest_marker("float64")
        if marker is not None:
            reason = marker.args[0] if marker.args else marker.kwargs["reason"]
            item.add_marker(
                pytest.mark.skip(reason=f"float64 off (JAXFRAMES_TEST_X64=0): {reason}")
            )


def pytest_report_header(config):
    """The versions of the reference libraries the tests compare against, and the float mode."""
    from importlib.metadata import PackageNotFoundError, version

    found = []
    for name in ("jax", "numpy", "scipy", "mpmath", "opencv-python-headless", "jaxlie", "evo"):
        try:
            found.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            found.append(f"{name} (not installed: its comparisons are skipped)")
    mode = "on" if X64 else "off (JAXFRAMES_TEST_X64=0)"
    return ["references: " + ", ".join(found), f"jax_enable_x64: {mode}"]
