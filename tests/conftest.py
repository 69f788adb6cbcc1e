"""Test configuration: float64 and strict promotion, as diffrax and optimistix run theirs.

Strict promotion makes any silent rank or dtype promotion inside jaxframes an error, so the
suite checks that the library never relies on one. Float32 behaviour is tested explicitly by
passing float32 arrays (the output dtype must follow the input dtype).
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_report_header(config):
    """The versions of the reference libraries the tests compare against."""
    from importlib.metadata import PackageNotFoundError, version

    found = []
    for name in ("jax", "numpy", "scipy", "mpmath", "opencv-python-headless", "jaxlie", "evo"):
        try:
            found.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            found.append(f"{name} (not installed: its comparisons are skipped)")
    return "references: " + ", ".join(found)
