"""Writing one evaluated run: the same files as ``jaxloc run`` (trajectory.tum,
frames.csv, metrics.json, config.yaml, trajectory.geojson with a geo-referenced route).

Batched runs (:func:`jaxloc.slam.run_batch`) and the ORB-VO baseline produce their
results outside :func:`jaxloc.slam._run.run_method`, so their files are written here.
"""

from __future__ import annotations

from jaxloc.slam._run import trajectory_metrics, write_geojson, write_outputs as write_run_outputs

__all__ = ["trajectory_metrics", "write_geojson", "write_run_outputs"]
