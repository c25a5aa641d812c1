"""Host-side views of a run: the trajectory figure (matplotlib) and a Rerun recording.

    fig = trajectory_figure([Track("MDS", est_xyz, used_grp, replaced)], gt_xyz, route_xz)
    save_figure(fig, "trajectory.png")

    log = RerunLog(seq, path="run.rrd", route_xz=route_xz)      # rerun-sdk: jaxloc[viz]
    run_sequence(seq, cfg, route, on_chunk=log.on_chunk, on_state=log.on_state); log.close()
"""

from jaxloc.viz._figure import Track as Track, driven_extent as driven_extent, save_figure as save_figure, trajectory_figure as trajectory_figure
from jaxloc.viz._rerun import ENTITY_PATHS as ENTITY_PATHS, RerunLog as RerunLog, rerun_blueprint as rerun_blueprint
