"""Run-folder files shared by every method (per-frame table, metrics, GeoJSON)."""

from jaxloc.outputs._files import (
    FRAME_COLUMNS as FRAME_COLUMNS,
    frames_csv as frames_csv,
    trajectory_metrics as trajectory_metrics,
    write_geojson as write_geojson,
)
