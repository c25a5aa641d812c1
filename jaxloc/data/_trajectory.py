"""Timestamped camera trajectories on the host: the type, file I/O and time association.

Everything here is NumPy float64 and never jitted: trajectories are what the pipeline
writes and what the metrics read, and UNIX timestamps lose milliseconds in float32.

Formats (see ``docs/formats.md``, "Trajectories"):

- TUM: ``t tx ty tz qx qy qz qw`` per line, ``#`` comments; whitespace or comma separated.
- KITTI odometry: 12 floats per line = row-major 3×4 ``T_world_cam0``; times in ``times.txt``.
- EuRoC ground truth CSV: ``#timestamp [ns], p_RS_R_x [m], p_RS_R_y, p_RS_R_z,
  q_RS_w, q_RS_x, q_RS_y, q_RS_z, ...`` (note the **wxyz** order), times in nanoseconds.

Poses are ``T_world_cam`` (camera-to-world): a point ``p_cam`` maps to
``p_world = R p_cam + t``; ``positions`` are the camera centres in the world frame.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import ArrayLike, Float, Int
from scipy.spatial.transform import Rotation

from jaxloc.errors import JaxlocError
from jaxloc.io import atomic_write_text

__all__ = [
    "Trajectory",
    "read_tum",
    "write_tum",
    "read_kitti_poses",
    "write_kitti_poses",
    "read_times",
    "write_times",
    "read_euroc_gt",
    "read_trajectory",
    "associate",
    "associate_trajectories",
]

PathLike = str | os.PathLike


# --------------------------------------------------------------------------- the type


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """A timestamped sequence of camera poses ``T_world_cam``.

    **Fields:**

    - `timestamps`: (N,) float64, seconds, strictly increasing.
    - `positions`: (N, 3) float64, camera centres in the world frame (metres, or the
      estimate's own unit before scale alignment).
    - `quats_xyzw`: (N, 4) float64, unit quaternions of the camera-to-world rotation,
      scalar last (TUM order). Normalised on construction.
    - `name`: where the trajectory came from (a file path, or a label); used in errors.
    """

    timestamps: Float[ArrayLike, " N"]
    positions: Float[ArrayLike, "N 3"]
    quats_xyzw: Float[ArrayLike, "N 4"]
    name: str | os.PathLike = ""

    def __post_init__(self):
        t = np.array(self.timestamps, dtype=np.float64).reshape(-1)
        p = np.array(self.positions, dtype=np.float64)
        q = np.array(self.quats_xyzw, dtype=np.float64)
        n = t.shape[0]
        if p.shape != (n, 3) or q.shape != (n, 4):
            raise ValueError(
                f"Trajectory: expected timestamps (N,), positions (N, 3), quats_xyzw (N, 4); "
                f"got {t.shape}, {p.shape}, {q.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError("Trajectory: non-finite timestamps, positions or quaternions")
        norm = np.linalg.norm(q, axis=-1, keepdims=True)
        if np.any(norm < 1e-12):
            raise ValueError("Trajectory: zero quaternion")
        if n > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("Trajectory: timestamps must strictly increase")
        q = q / norm
        for a in (t, p, q):
            a.setflags(write=False)  # frozen all the way down
        object.__setattr__(self, "timestamps", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "quats_xyzw", q)
        object.__setattr__(self, "name", os.fspath(self.name))

    # -- constructors

    @staticmethod
    def from_matrices(
        timestamps: Float[ArrayLike, " N"],
        T_world_cam: Float[ArrayLike, "N 4 4"] | Float[ArrayLike, "N 3 4"],
        name: str | os.PathLike = "",
    ) -> "Trajectory":
        """From (N, 4, 4) or KITTI-style (N, 3, 4) camera-to-world matrices.

        The rotation blocks are projected onto SO(3) (nearest rotation), so matrices read
        from text with 6-7 significant digits still give unit quaternions.
        """
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
            raise ValueError(f"Trajectory.from_matrices: expected (N, 4, 4) or (N, 3, 4), got {T.shape}")
        q = Rotation.from_matrix(T[:, :3, :3]).as_quat() if len(T) else np.zeros((0, 4))
        return Trajectory(np.asarray(timestamps, np.float64), T[:, :3, 3], q, name)

    @staticmethod
    def from_se3(timestamps: Float[ArrayLike, " N"], T_world_cam: jaxlie.SE3, name: str | os.PathLike = "") -> "Trajectory":
        """From a batched jaxlie ``SE3`` (e.g. the scan's stacked poses), as float64 on the host."""
        wxyz_xyz = np.asarray(T_world_cam.wxyz_xyz, dtype=np.float64).reshape(-1, 7)
        return Trajectory(
            np.asarray(timestamps, np.float64), wxyz_xyz[:, 4:], np.roll(wxyz_xyz[:, :4], -1, axis=1), name
        )

    # -- views

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    @property
    def quats_wxyz(self) -> np.ndarray:
        """(N, 4) unit quaternions, scalar first (jaxlie / EuRoC / evo order)."""
        return np.roll(self.quats_xyzw, 1, axis=1)

    def rotation_matrices(self) -> np.ndarray:
        """(N, 3, 3) rotations ``R_world_cam``."""
        if len(self) == 0:
            return np.zeros((0, 3, 3))
        return Rotation.from_quat(self.quats_xyzw).as_matrix()

    def as_matrices(self) -> np.ndarray:
        """(N, 4, 4) homogeneous ``T_world_cam`` float64."""
        T = np.zeros((len(self), 4, 4))
        T[:, :3, :3] = self.rotation_matrices()
        T[:, :3, 3] = self.positions
        T[:, 3, 3] = 1.0
        return T

    def as_se3(self, dtype=jnp.float32) -> jaxlie.SE3:
        """Batched jaxlie ``SE3`` of the poses (dtype float32 unless x64 is on and asked for)."""
        wxyz_xyz = np.concatenate([self.quats_wxyz, self.positions], axis=1)
        return jaxlie.SE3(jnp.asarray(wxyz_xyz, dtype=dtype))

    def path_length(self) -> float:
        """Length of the polyline through the positions (same unit as ``positions``)."""
        if len(self) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))

    def select(self, idx: Int[ArrayLike, " M"] | slice) -> "Trajectory":
        """The poses at ``idx`` (an index array in increasing order, or a slice)."""
        return Trajectory(self.timestamps[idx], self.positions[idx], self.quats_xyzw[idx], self.name)

    def with_positions(self, positions: Float[ArrayLike, "N 3"]) -> "Trajectory":
        return Trajectory(self.timestamps, positions, self.quats_xyzw, self.name)

    def transformed(
        self,
        rotation: Float[ArrayLike, "3 3"],
        translation: Float[ArrayLike, " 3"],
        scale: Float[ArrayLike, ""] = 1.0,
    ) -> "Trajectory":
        """Left-apply the similarity ``x -> s R x + t`` (positions scaled, rotations ``R · R_i``)."""
        R = np.asarray(rotation, np.float64)
        t = np.asarray(translation, np.float64)
        p = float(scale) * self.positions @ R.T + t
        if len(self) == 0:
            return self.with_positions(p)
        q = (Rotation.from_matrix(R) * Rotation.from_quat(self.quats_xyzw)).as_quat()
        return Trajectory(self.timestamps, p, q, self.name)


# --------------------------------------------------------------------------- parsing


def _read_lines(path: pathlib.Path, what: str) -> list[str]:
    if path.is_dir():
        raise JaxlocError(path, f"is a directory, expected a {what}")
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: tolerate a BOM
    except FileNotFoundError:
        raise JaxlocError(path, f"{what} not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise JaxlocError(path, f"cannot read {what}: {e}") from None
    return text.splitlines()


def _parse_table(
    path: pathlib.Path, what: str, ncols: int, at_least: bool = False
) -> tuple[list[list[str]], np.ndarray]:
    """Split the non-comment lines into fields; returns (rows of strings, 1-based line numbers)."""
    rows, linenos = [], []
    for k, line in enumerate(_read_lines(path, what), start=1):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("%"):
            continue
        fields = s.replace(",", " ").split()
        if len(fields) != ncols and not (at_least and len(fields) > ncols):
            want = f"at least {ncols}" if at_least else f"{ncols}"
            raise JaxlocError(path, f"line {k}: expected {want} columns in a {what}, got {len(fields)}")
        rows.append(fields[:ncols])
        linenos.append(k)
    if not rows:
        raise JaxlocError(path, f"empty {what}: no poses (only comments or blank lines)")
    return rows, np.asarray(linenos)


def _to_float(path: pathlib.Path, rows: list[list[str]], linenos: np.ndarray) -> np.ndarray:
    out = np.empty((len(rows), len(rows[0])), dtype=np.float64)
    for i, fields in enumerate(rows):
        try:
            out[i] = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise JaxlocError(path, f"line {linenos[i]}: expected a number, got {bad[:40]!r}") from None
    bad_rows = np.flatnonzero(~np.all(np.isfinite(out), axis=1))
    if bad_rows.size:
        raise JaxlocError(path, f"line {linenos[bad_rows[0]]}: non-finite value (nan or inf)")
    return out


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _check_increasing(path: pathlib.Path, t: np.ndarray, linenos: np.ndarray) -> None:
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        k = bad[0]
        kind = "duplicate" if d[k] == 0 else "non-monotonic"
        raise JaxlocError(
            path,
            f"line {linenos[k + 1]}: {kind} timestamp {float(t[k + 1])!r} (line {linenos[k]} has {float(t[k])!r}); "
            "timestamps must strictly increase",
        )


def _check_quats(path: pathlib.Path, q: np.ndarray, linenos: np.ndarray) -> None:
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(n < 1e-6)
    if bad.size:
        raise JaxlocError(path, f"line {linenos[bad[0]]}: zero quaternion")


def _check_rotations(path: pathlib.Path, R: np.ndarray, linenos: np.ndarray) -> None:
    # Text files carry ~7 digits; anything far from a rotation is a wrong file, not rounding.
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > 1e-3) | (det < 0))
    if bad.size:
        raise JaxlocError(path, f"line {linenos[bad[0]]}: the 3x3 block is not a rotation matrix")


# --------------------------------------------------------------------------- TUM


def read_tum(path: PathLike) -> Trajectory:
    """Read a TUM trajectory file (``t tx ty tz qx qy qz qw``; seconds, ``T_world_cam``).

    Blank lines and lines starting with ``#`` are skipped; fields may be separated by
    spaces, tabs or commas. Raises :class:`JaxlocError` naming the file and line for a
    wrong column count, a non-number, a zero quaternion, non-increasing timestamps, or
    an empty file.
    """
    path = pathlib.Path(path)
    rows, lines = _parse_table(path, "TUM trajectory (t tx ty tz qx qy qz qw)", 8)
    m = _to_float(path, rows, lines)
    _check_increasing(path, m[:, 0], lines)
    _check_quats(path, m[:, 4:8], lines)
    return Trajectory(m[:, 0], m[:, 1:4], m[:, 4:8], os.fspath(path))


def _fmt(x: float) -> str:
    return repr(float(x))  # shortest string that reads back to the same float64


def write_tum(path: PathLike, traj: Trajectory, header: bool = True) -> None:
    """Write ``traj`` as a TUM file (space separated, full float64 precision), atomically."""
    lines = ["# timestamp tx ty tz qx qy qz qw"] if header else []
    for t, p, q in zip(traj.timestamps, traj.positions, traj.quats_xyzw):
        lines.append(" ".join(_fmt(v) for v in (t, *p, *q)))
    atomic_write_text(path, "\n".join(lines) + "\n")


# --------------------------------------------------------------------------- KITTI


def read_times(path: PathLike) -> np.ndarray:
    """(N,) float64 seconds from a KITTI ``times.txt`` (one number a line), strictly increasing."""
    path = pathlib.Path(path)
    rows, lines = _parse_table(path, "times file (one timestamp a line)", 1)
    t = _to_float(path, rows, lines)[:, 0]
    _check_increasing(path, t, lines)
    return t


def write_times(path: PathLike, timestamps: Float[ArrayLike, " N"]) -> None:
    """Write a KITTI ``times.txt`` (one timestamp in seconds a line), atomically."""
    atomic_write_text(path, "".join(_fmt(t) + "\n" for t in np.asarray(timestamps, np.float64).reshape(-1)))


def read_kitti_poses(
    path: PathLike,
    times: Float[ArrayLike, " N"] | PathLike | None = None,
) -> Trajectory:
    """Read a KITTI odometry poses file (12 floats a line = row-major 3×4 ``T_world_cam0``).

    ``times`` are the timestamps in seconds: an array, the path of a times file, or
    ``None`` for the ``times.txt`` next to ``path`` (an error if there is none). Errors
    name the file and line; a pose/time count mismatch is an error.
    """
    path = pathlib.Path(path)
    rows, lines = _parse_table(path, "KITTI poses file (12 numbers a line)", 12)
    T = _to_float(path, rows, lines).reshape(-1, 3, 4)
    _check_rotations(path, T[:, :, :3], lines)
    if times is None:
        times = path.parent / "times.txt"
        if not times.is_file():
            raise JaxlocError(path, f"KITTI poses carry no timestamps and there is no {times.name} next to it")
    if isinstance(times, (str, os.PathLike)):
        times_path = pathlib.Path(times)
        t = read_times(times_path)
    else:
        times_path = path
        t = np.asarray(times, np.float64).reshape(-1)
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise JaxlocError(path, "timestamps given for the poses must strictly increase")
    if t.shape[0] != T.shape[0]:
        raise JaxlocError(times_path, f"has {t.shape[0]} timestamps but {path} has {T.shape[0]} poses")
    return Trajectory.from_matrices(t, T, os.fspath(path))


def write_kitti_poses(path: PathLike, traj: Trajectory, times_path: PathLike | None = None) -> None:
    """Write ``traj`` as a KITTI poses file (row-major 3×4), and its times to ``times_path`` if given."""
    T = traj.as_matrices()[:, :3, :]
    atomic_write_text(path, "".join(" ".join(_fmt(v) for v in M.reshape(-1)) + "\n" for M in T))
    if times_path is not None:
        write_times(times_path, traj.timestamps)


# --------------------------------------------------------------------------- EuRoC


def read_euroc_gt(path: PathLike) -> Trajectory:
    """Read an EuRoC ground-truth CSV (``state_groundtruth_estimate0/data.csv``).

    Columns: timestamp in ns, position xyz (m), quaternion **w x y z**, then anything
    (velocities, biases) which is ignored. Returns seconds and xyzw quaternions. Note
    this is the body (IMU) frame ``T_world_body``, not a camera.
    """
    path = pathlib.Path(path)
    rows, lines = _parse_table(path, "EuRoC ground-truth CSV (ns, p xyz, q wxyz, ...)", 8, at_least=True)
    m = _to_float(path, rows, lines)
    # Integer nanoseconds parsed exactly, then split so float64 keeps sub-µs resolution.
    try:
        ns = np.array([int(r[0]) for r in rows], dtype=np.int64)
        t = (ns // 1_000_000_000).astype(np.float64) + (ns % 1_000_000_000).astype(np.float64) * 1e-9
    except ValueError:  # a float-valued timestamp column; fine too
        t = m[:, 0] * 1e-9
    _check_increasing(path, t, lines)
    _check_quats(path, m[:, 4:8], lines)
    return Trajectory(t, m[:, 1:4], np.roll(m[:, 4:8], -1, axis=1), os.fspath(path))


# --------------------------------------------------------------------------- any


def _count_columns(path: pathlib.Path, what: str) -> int:
    for k, line in enumerate(_read_lines(path, what), start=1):
        s = line.strip()
        if s and not s.startswith("#") and not s.startswith("%"):
            return len(s.replace(",", " ").split())
    raise JaxlocError(path, f"empty {what}: no poses (only comments or blank lines)")


def read_trajectory(path: PathLike, **sequence_options) -> Trajectory:
    """Read a trajectory in whichever format ``path`` holds.

    - a directory: a sequence directory's ``poses.txt`` + ``times.txt`` (KITTI layout),
      or an EuRoC ``mav0`` (or its parent) with ``state_groundtruth_estimate0/data.csv``;
      else any sequence folder :func:`jaxloc.data.open_sequence` opens (a RobotCar
      traversal, an EuRoC folder with ``groundtruth_tum.txt``), whose ground truth at
      its frames is read (:func:`jaxloc.data.sequence_ground_truth`; `sequence_options`
      go to the loader, e.g. ``models_dir``);
    - a ``.csv`` file: EuRoC ground truth;
    - a text file with 8 columns: TUM; with 12 columns: KITTI poses (``times.txt`` next to it).
    """
    path = pathlib.Path(path)
    if path.is_dir():
        if (path / "poses.txt").is_file():
            return read_kitti_poses(path / "poses.txt", path / "times.txt")
        for gt in (
            path / "state_groundtruth_estimate0" / "data.csv",
            path / "mav0" / "state_groundtruth_estimate0" / "data.csv",
        ):
            if gt.is_file():
                return read_euroc_gt(gt)
        from jaxloc.data._detect import detect_format, sequence_ground_truth  # the loaders import this module

        try:
            detect_format(path)
        except JaxlocError as e:
            raise JaxlocError(
                path, "no trajectory in this directory (expected poses.txt + times.txt, an EuRoC mav0, or a "
                f"RobotCar or EuRoC sequence with ground truth): {e.problem}",
            ) from None
        return sequence_ground_truth(path, **sequence_options)
    if not path.exists():
        raise JaxlocError(path, "trajectory file not found")
    if path.suffix.lower() == ".csv":
        return read_euroc_gt(path)
    what = "trajectory file (TUM: 8 columns, or KITTI: 12 columns)"
    n = _count_columns(path, what)
    if n == 8:
        return read_tum(path)
    if n == 12:
        return read_kitti_poses(path)
    raise JaxlocError(path, f"expected a TUM (8 columns) or KITTI (12 columns) trajectory, the first pose has {n} columns")


# --------------------------------------------------------------------------- association


def associate(
    stamps_a: Float[ArrayLike, " Na"],
    stamps_b: Float[ArrayLike, " Nb"],
    max_diff: float = 0.01,
    offset_b: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Pair timestamps by nearest time, one-to-one, as evo's ``associate_trajectories``.

    Every stamp of the trajectory with fewer poses looks up its nearest stamp in the other
    (ties go to the earlier one), kept when ``|Δt| <= max_diff`` seconds. Unlike evo, a
    stamp of the longer side is never used twice: when two stamps pick the same partner,
    the closer pair is kept (this only differs from evo when ``max_diff`` exceeds half
    the frame interval). ``offset_b`` (s) is added to ``stamps_b`` before matching.

    Both inputs must be increasing. Returns ``(idx_a, idx_b)``, int64 (M,), increasing.
    """
    a = np.asarray(stamps_a, np.float64).reshape(-1)
    b = np.asarray(stamps_b, np.float64).reshape(-1) + float(offset_b)
    if a.size == 0 or b.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    swap = b.size > a.size  # iterate over the shorter one, as evo does
    short, long_ = (a, b) if swap else (b, a)
    # Candidates: the first later stamp (j) and the last earlier-or-equal one (j - 1).
    j = np.searchsorted(long_, short, side="right")
    d_ub = np.where(j < long_.size, long_[np.minimum(j, long_.size - 1)] - short, np.inf)
    d_lb = np.where(j > 0, short - long_[np.maximum(j - 1, 0)], np.inf)
    use_ub = (d_ub <= max_diff) & (d_ub < d_lb)
    use_lb = ~use_ub & (d_lb <= max_diff) & (d_lb <= d_ub)
    i_short = np.flatnonzero(use_ub | use_lb)
    i_long = np.where(use_ub, j, j - 1)[i_short]
    dt = np.abs(long_[i_long] - short[i_short])
    # One-to-one: for repeated partners keep the closest (stable order breaks ties by time).
    order = np.lexsort((dt, i_long))
    first = np.ones(order.size, bool)
    first[1:] = i_long[order][1:] != i_long[order][:-1]
    keep = np.sort(order[first])
    i_short, i_long = i_short[keep].astype(np.int64), i_long[keep].astype(np.int64)
    return (i_long, i_short) if not swap else (i_short, i_long)


def associate_trajectories(
    traj_a: Trajectory,
    traj_b: Trajectory,
    max_diff: float = 0.01,
    offset_b: float = 0.0,
) -> tuple[Trajectory, Trajectory]:
    """The two trajectories reduced to their associated poses (see :func:`associate`).

    Raises :class:`JaxlocError` (naming ``traj_b``) when no pose pairs within ``max_diff``.
    """
    ia, ib = associate(traj_a.timestamps, traj_b.timestamps, max_diff, offset_b)
    if ia.size == 0:
        span = lambda t: f"[{t[0]:.6f}, {t[-1]:.6f}] s" if len(t) else "empty"  # noqa: E731
        raise JaxlocError(
            traj_b.name or "estimate",
            f"no timestamps match {traj_a.name or 'the reference'} within max_diff={max_diff} s "
            f"(times {span(traj_b.timestamps)} vs {span(traj_a.timestamps)})",
        )
    return traj_a.select(ia), traj_b.select(ib)
