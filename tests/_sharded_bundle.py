"""Run in a fresh process with 4 host devices (see test_sharding.py): a bundle adjustment
(`lsq.colmap_problem` of the COLMAP text model in the directory given as the first argument)
solved by the Schur solver given as the second ("schur" or "schur_pcg") with its observations
and points sharded over a 4-device mesh, against the unsharded solve.

Prints one JSON line: both costs, the largest difference of the optimised values, whether the
optimised points stay split over the devices, and the collectives in the compiled program.
"""

from __future__ import annotations

import os
import sys

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
).strip()

import collections  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

jax.config.update("jax_enable_x64", True)

from _compiled import compiled_solve  # noqa: E402

from jaxframes import io, lsq  # noqa: E402


def main(directory: Path, solver: str) -> None:
    model = (
        io.read_colmap_cameras(directory / "cameras.txt"),
        io.read_colmap_images(directory / "images.txt"),
        io.read_colmap_points3D(directory / "points3D.txt"),
    )
    problem = lsq.colmap_problem(*model)
    fixed = {"poses": np.arange(len(problem.image_ids)) < 2}
    reference = lsq.solve(
        problem.values, problem.factors, fixed=fixed, eliminate="points", linear_solver=solver
    )

    # Observations (the factors' data) and points split along their first axis.
    rows = NamedSharding(Mesh(np.array(jax.devices()), ("rows",)), PartitionSpec("rows"))
    (f,) = problem.factors
    sharded = dataclasses.replace(f, data=jax.device_put(f.data, rows))
    values = dict(problem.values, points=jax.device_put(problem.values["points"], rows))
    result = lsq.solve(values, (sharded,), fixed=fixed, eliminate="points", linear_solver=solver)
    program = compiled_solve(
        values, (sharded,), fixed=fixed, eliminate="points", linear_solver=solver
    ).as_text()
    collectives = collections.Counter(
        re.findall(r"\b(all-reduce|all-gather|reduce-scatter|all-to-all)\(", program)
    )
    points = result.values["points"]
    print(
        json.dumps(
            {
                "devices": len(jax.devices()),
                "observations": int(f.indices[0].shape[0]),
                "reference_cost": float(reference.cost),
                "sharded_cost": float(result.cost),
                "ok": bool(reference.ok) and bool(result.ok),
                "largest_difference": max(
                    float(np.max(np.abs(np.asarray(result.values[k]) - reference.values[k])))
                    for k in values
                ),
                "points_on_devices": len({s.device for s in points.addressable_shards}),
                "points_shard_rows": int(points.addressable_shards[0].data.shape[0]),
                "collectives": dict(collectives),
            }
        )
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
