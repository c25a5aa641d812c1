"""A screenshot of a jaxloc Rerun recording in Rerun's own viewer, at a chosen frame.

    .venv/bin/python eval/rerun_screenshot.py RUN.rrd --out docs/figures/rerun_demo_heavy_rain.png [--frame K]
    xvfb-run -a .venv/bin/python eval/rerun_screenshot.py RUN.rrd --windowed --out PNG

Rerun's viewer (``rerun``, from rerun-sdk) is started headless (``rerun.Viewer.spawn(
headless=True)``: no window, no X server), or with `--windowed` as a window on the
display (a virtual one under ``xvfb-run``, Debian's xvfb), and opens the recording with the layout it
carries (:func:`jaxloc.viz.rerun_blueprint`); the time cursor goes to frame `--frame`
(default: the last, so the whole drive shows), and once the viewer reports nothing left
to load the screenshot is taken and written atomically. The viewer draws through Vulkan:
without a GPU, a software device such as Mesa's llvmpipe (Debian's
``mesa-vulkan-drivers``) is enough.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import socket
import sys
import tempfile
import time

from jaxloc.cli import Parser, script
from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_bytes

# After the viewer reports the recording loaded, the image and the point cloud are
# decoded and uploaded on later frames: on llvmpipe (2 cores) the first screenshot 1 s
# after loading still showed the views' loading marks, 3 s later they were drawn.
_SETTLE_S = 3.0


def screenshot(rrd: pathlib.Path, out: pathlib.Path, *, width: int, height: int, frame: int | None, timeout_s: float,
               windowed: bool = False) -> int:  # fmt: skip
    """Draw `rrd` in a Rerun viewer of `width` × `height` points (headless, or a window on
    ``$DISPLAY`` with `windowed`) at `frame` (None: the last), and save the PNG to `out`.
    Returns the frame shown."""
    try:
        import rerun as rr
    except ModuleNotFoundError:
        raise JaxlocError("rerun", "the screenshot needs rerun-sdk: pip install 'jaxloc[viz]'") from None
    if not rrd.is_file():
        raise JaxlocError(rrd, "no such recording")
    viewer_bin = pathlib.Path(sys.executable).with_name("rerun")
    viewer_bin = viewer_bin if viewer_bin.exists() else shutil.which("rerun")
    if viewer_bin is None:
        raise JaxlocError("rerun", "the viewer executable that comes with rerun-sdk is not on PATH")
    if windowed and not os.environ.get("DISPLAY"):
        raise JaxlocError("--windowed", "no DISPLAY: run it under xvfb-run -a, or leave --windowed out for the headless viewer")
    with socket.socket() as s:  # a free port: a viewer already on 9876 must not get our recording
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
    os.environ.setdefault("RUST_LOG", "error")  # the viewer logs its start-up to our stderr otherwise
    draw = "windowed" if windowed else "headless"
    with tempfile.TemporaryFile() as log:
        # the viewer writes to the stderr it inherits; a viewer that cannot draw panics
        # there with a Rust backtrace, so it gets a file instead, and its first line of
        # complaint goes into our one-line error
        saved = os.dup(2)
        try:
            os.dup2(log.fileno(), 2)
            viewer = rr.Viewer.spawn(headless=not windowed, port=port, hide_welcome_screen=True, executable_path=os.fspath(viewer_bin),
                                     extra_args=["--window-size", f"{width}x{height}"])  # fmt: skip
        except Exception as e:  # a viewer that exits at start: one line
            raise JaxlocError("rerun", f"cannot start the {draw} viewer: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        try:
            try:
                opened = viewer.open([os.fspath(rrd.resolve())])
            except ConnectionError:  # the viewer started, then exited before answering
                log.seek(0)
                said = next((ln.strip() for ln in log.read().decode(errors="replace").splitlines() if "panicked" in ln or "error" in ln.lower()), "")
                raise JaxlocError("rerun", f"the {draw} viewer exited before opening the recording ({said or 'no message'}); without a GPU it "
                                  "draws through a software Vulkan device such as Mesa's llvmpipe (Debian's mesa-vulkan-drivers)") from None
            if not opened.store_ids:
                raise JaxlocError(rrd, "the viewer opened no recording from it")
            deadline = time.monotonic() + timeout_s
            state = viewer.get_state()
            while state.loading:
                if time.monotonic() > deadline:
                    raise JaxlocError(rrd, f"the viewer was still loading it after {timeout_s:.0f} s")
                time.sleep(0.5)
                state = viewer.get_state()
            rec = next(r for r in state.recordings if r.store_id == state.active_recording)
            frames = next((t for t in rec.timelines if t.name == "frame"), None)
            if frames is None:
                raise JaxlocError(rrd, "the recording has no 'frame' timeline (not a jaxloc run?)")
            k = frames.end if frame is None else frame
            if not frames.start <= k <= frames.end:
                raise JaxlocError(rrd, f"frame {k} is outside the recording's {frames.start}..{frames.end}")
            viewer.set_time("frame", sequence=int(k), play_state="paused")
            time.sleep(_SETTLE_S)
            png = viewer.take_screenshot()
        finally:
            try:
                viewer.quit()
            except ConnectionError:  # already gone
                pass
    atomic_write_bytes(out, png)  # makes the folder
    return int(k)


@script
def main(argv: list[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("rrd", type=pathlib.Path, help="a recording from `jaxloc run ... --rerun FILE.rrd`")
    p.add_argument("--out", type=pathlib.Path, required=True, help="the PNG to write")
    p.add_argument("--frame", type=int, default=None, help="the frame to show (default: the last)")
    p.add_argument("--width", type=int, default=1600, help="the viewer's width in points")
    p.add_argument("--height", type=int, default=1000, help="the viewer's height in points")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the recording to load")
    p.add_argument("--windowed", action="store_true", help="a viewer window on $DISPLAY (e.g. under xvfb-run) instead of headless")
    a = p.parse_args(argv)
    k = screenshot(a.rrd, a.out, width=a.width, height=a.height, frame=a.frame, timeout_s=a.timeout, windowed=a.windowed)
    print(f"wrote {a.out} (frame {k})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
