"""`pose.p3p` in float32 on configurations with nearly parallel bearings, against the error
that rounding its input to float32 alone causes (a float64 solve of the same float32 input).

    python benchmarks/p3p_float32.py

Per configuration, 2000 random poses; "error" is the largest entry error of the valid solution
closest to the true pose, over the triples with a valid solution ("found" their share).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxframes as jf

jax.config.update("jax_enable_x64", True)
N = 2000


def _configurations(rng):
    """Camera-frame triples: generic (about 6 units ahead), distant (about 1000 ahead), thin
    triangles (the third point `off` per axis from the line through the other two, about 2.3 apart),
    and points near the camera's plane (rays nearly 90 degrees off the axis)."""
    ahead = np.array([0.0, 0.0, 6.0])
    yield "generic", rng.normal(size=(N, 3, 3)) + ahead
    yield "distant (1000 ahead)", rng.normal(size=(N, 3, 3)) + 1000 * ahead / 6
    for off in (1e-1, 1e-2):
        a, b = rng.normal(size=(N, 3)) + ahead, rng.normal(size=(N, 3)) + ahead
        c = 0.3 * a + 0.7 * b + off * rng.normal(size=(N, 3))
        yield f"thin triangle, {off:g} off the line", np.stack([a, b, c], axis=1)
    angle, radius = rng.uniform(0, 2 * np.pi, (N, 3)), rng.uniform(3, 6, (N, 3))
    z = 0.01 * rng.uniform(0.5, 1.5, (N, 3))
    yield (
        "near the camera's plane",
        np.stack([radius * np.cos(angle), radius * np.sin(angle), z], -1),
    )


def _closest(solutions, valid, T):
    error = np.abs(np.asarray(solutions, np.float64) - T[:, None]).max(axis=(-2, -1))
    return np.where(np.asarray(valid), error, np.inf).min(axis=-1)


def main() -> None:
    rng = np.random.default_rng(0)
    print(
        "| configuration | float64 of float32 input: median | p99 | float32: median | p99 | found |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, X_cam in _configurations(rng):
        T = np.asarray(jf.se3.exp(jnp.asarray(rng.normal(size=(N, 6)))))
        X_world = np.einsum("nji,nkj->nki", T[:, :3, :3], X_cam - T[:, None, :3, 3])
        X, P = X_world.astype(np.float32), X_cam.astype(np.float32)
        floor = _closest(*jf.pose.p3p(X.astype(np.float64), P.astype(np.float64)), T)
        error = _closest(*jf.pose.p3p(X, P), T)
        found = np.isfinite(error)
        floor, error = floor[np.isfinite(floor)], error[found]
        print(
            f"| {name} | {np.median(floor):.1e} | {np.quantile(floor, 0.99):.1e} | "
            f"{np.median(error):.1e} | {np.quantile(error, 0.99):.1e} | "
            f"{found.mean():.1%} |"
        )


if __name__ == "__main__":
    main()
