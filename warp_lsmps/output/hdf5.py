"""``fields.h5``: the particle and surface fields of a run, one HDF5 group per output frame.

Layout (``docs/outputs.md``)::

    /                       attrs: format = "warp-lsmps-results", format_version, complete,
                            case, geometry, params (JSON), solver_options (JSON), l0 [m],
                            version, warp_version, device, git_revision, created, units,
                            output_interval [s], failure (only after a failed run: its message)
    /walls/position         (Nw, d) wall nodes [m];  /walls/normal (Nw, d)
    /frames/000000/...      one group per frame (attrs time [s], step, report (JSON of the case's
                            errors against theory), failure (the diagnostic frame of a failed
                            run only)), one dataset per field of
                            :mod:`warp_lsmps.output.fields`
    /topology/vertex_ids    0, 1, 2, ... (the polyvertex connectivity the XDMF sidecar slices)
    /diagnostics/<name>     one row per step: time, dt, step, volume_error, max_divergence,
                            ppe_iterations, ppe_residual, ... (NaN where a step lacks the value)

The file is created complete (metadata and walls) under a temporary name and renamed; each frame
is then appended with the file opened, written and closed again, so between frames the file on
disk is always consistent and readable (also while the run goes on; readers open it without
HDF5 file locking). ``complete`` turns true when the run ends normally.
"""

import dataclasses
import os

import h5py
import numpy as np

from ..checkpoint import atomic_path
from ..jsonable import dumps, loads

__all__ = ["Hdf5Writer", "read_results", "Results", "FORMAT"]

FORMAT = "warp-lsmps-results"
FORMAT_VERSION = 1


def open_h5(path: str, mode: str):
    """h5py.File without HDF5 file locking (so a results file can be read while a run appends to it)."""
    try:
        return h5py.File(path, mode, locking=False)
    except TypeError:  # h5py < 3.5
        return h5py.File(path, mode)


VERTEX_IDS = "/topology/vertex_ids"


def ensure_vertex_ids(f, n: int):
    """Make ``/topology/vertex_ids`` hold at least 0 .. n - 1 (the polyvertex connectivity of the
    XDMF sidecar; an open, writable h5py file)."""
    if VERTEX_IDS not in f:
        f.create_dataset(VERTEX_IDS, data=np.arange(max(n, 1), dtype=np.int64), maxshape=(None,), chunks=(4096,))
    ds = f[VERTEX_IDS]
    if len(ds) < n:
        old = len(ds)
        ds.resize((n,))
        ds[old:] = np.arange(old, n, dtype=np.int64)


def diagnostics_row(diag) -> dict:
    """Numeric columns of a Diagnostics dataclass; nested dicts flattened (``fallbacks_linear``), None as NaN."""
    row = {}
    for k, v in dataclasses.asdict(diag).items():
        if k.startswith("_"):  # (not a column: e.g. Diagnostics._pending)
            continue
        if isinstance(v, dict):
            row.update({f"{k}_{kk}": vv for kk, vv in v.items()})
        else:
            row[k] = v
    return {k: (np.nan if v is None else float(v)) for k, v in row.items() if v is None or np.isscalar(v)}


class Hdf5Writer:
    """Appends output frames of a run to ``path``.

    Args:
        path: the ``fields.h5`` to write.
        metadata: flat dict of root attributes (:func:`warp_lsmps.output.metadata.run_metadata`).
        walls: static wall-node arrays (:func:`warp_lsmps.output.fields.wall_fields`).
        resume_time: continue an existing file (a restart): frames and diagnostics rows later
            than this time [s] are removed, the rest kept. None: start a new file.
    """

    def __init__(self, path: str, metadata: dict, walls: dict, resume_time: float | None = None):
        self.path = path
        if resume_time is not None and os.path.exists(path):
            self._truncate_after(resume_time)
        else:
            tmp = atomic_path(path)
            with open_h5(tmp, "w") as f:
                f.attrs["format"] = FORMAT
                f.attrs["format_version"] = FORMAT_VERSION
                f.attrs["complete"] = False
                for k, v in metadata.items():
                    f.attrs[k] = v
                g = f.create_group("walls")
                for k, v in walls.items():
                    g.create_dataset(k, data=v)
                ensure_vertex_ids(f, len(walls.get("position", ())))
                f.create_group("frames")
                f.create_group("diagnostics")
            os.replace(tmp, path)
        self._pending = []

    def _truncate_after(self, t: float):
        with open_h5(self.path, "a") as f:
            f.attrs["complete"] = False
            if "failure" in f.attrs:  # a restart continues from before the failure
                del f.attrs["failure"]
            for name in list(f["frames"]):
                if f["frames"][name].attrs["time"] > t * (1 + 1e-12):
                    del f["frames"][name]
            d = f["diagnostics"]
            if "time" in d:
                keep = int(np.sum(d["time"][()] <= t * (1 + 1e-12)))
                for name in d:
                    d[name].resize((keep,))

    def drop_after(self, t: float):
        """Remove the frames and diagnostics rows (written or pending) later than simulated time
        ``t`` [s]: a time-step cut-back took the run back to ``t`` (:mod:`warp_lsmps.cutback`)."""
        self._pending = [d for d in self._pending if not d.time > t * (1 + 1e-12)]
        self._truncate_after(t)

    @property
    def frame_count(self) -> int:
        with open_h5(self.path, "r") as f:
            return len(f["frames"])

    def record_step(self, diag):
        """Keep one step's diagnostics for the next frame write (the object: its device counts are
        read when the frame is written, not at each step; ``Diagnostics._pending``)."""
        self._pending.append(diag)

    def write_frame(self, fields: dict, report: dict | None = None, failure: str | None = None) -> str:
        """Append one frame (the dict of :func:`~warp_lsmps.output.fields.frame_fields`) and the
        steps recorded since the last one. ``failure``: the message of a failed run, stored as the
        frame's ``failure`` attribute (its diagnostic frame). Returns the frame's group name."""
        with open_h5(self.path, "a") as f:
            frames = f["frames"]
            name = f"{len(frames):06d}"
            g = frames.create_group(name)
            g.attrs["time"] = float(fields["time"])
            g.attrs["step"] = int(fields["step"])
            g.attrs["report"] = dumps(report or {})
            if failure is not None:
                g.attrs["failure"] = str(failure)
            for k, v in fields.items():
                if isinstance(v, np.ndarray):
                    g.create_dataset(k, data=v)
            ensure_vertex_ids(f, len(fields["position"]))
            self._append_diagnostics(f["diagnostics"])
        return name

    def _append_diagnostics(self, d):
        rows, self._pending = [diagnostics_row(x) for x in self._pending], []
        if not rows:
            return
        n0 = len(d["time"]) if "time" in d else 0
        names = sorted(set().union(*rows) | set(d))
        for name in names:
            col = np.array([r.get(name, np.nan) for r in rows], dtype=np.float64)
            if name not in d:
                d.create_dataset(name, data=np.full(n0, np.nan), maxshape=(None,), chunks=(256,))
            ds = d[name]
            ds.resize((n0 + len(rows),))
            ds[n0:] = col

    def close(self, complete: bool = True, failure: str | None = None):
        """Write the steps recorded since the last frame; mark the run complete. ``failure``: the
        message of a failed run, stored as the root attribute ``failure``."""
        with open_h5(self.path, "a") as f:
            self._append_diagnostics(f["diagnostics"])
            f.attrs["complete"] = bool(complete)
            if failure is not None:
                f.attrs["failure"] = str(failure)


@dataclasses.dataclass
class Results:
    """A run's outputs as numpy arrays.

    Attributes:
        metadata: the root attributes (``params`` and ``solver_options`` decoded from JSON).
        times: (F,) frame times [s]. steps: (F,) step numbers.
        frames: one dict per frame, field name -> array (``docs/outputs.md``), plus ``time``,
            ``step`` and ``report`` (the case's errors against theory at that frame).
        walls: wall-node ``position`` and ``normal``.
        diagnostics: per-step columns (``time``, ``dt``, ``volume_error``, ``ppe_iterations``, ...).
    """

    metadata: dict
    times: np.ndarray
    steps: np.ndarray
    frames: list
    walls: dict
    diagnostics: dict

    def __len__(self) -> int:
        return len(self.frames)

    def field(self, name: str) -> list:
        """The arrays of field ``name`` over the frames (None where a frame lacks it)."""
        return [fr.get(name) for fr in self.frames]


def read_results(path: str) -> Results:
    """Read ``fields.h5`` (or the run folder holding it) into numpy arrays."""
    if os.path.isdir(path):
        path = os.path.join(path, "fields.h5")
    with open_h5(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path} is not a warp-lsmps results file (format attribute {f.attrs.get('format')!r})")
        meta = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
        for k in ("params", "solver_options"):
            if k in meta:
                meta[k] = loads(meta[k])
        frames = []
        for name in sorted(f["frames"]):
            g = f["frames"][name]
            fr = {k: g[k][()] for k in g}
            fr["time"] = float(g.attrs["time"])
            fr["step"] = int(g.attrs["step"])
            fr["report"] = loads(g.attrs["report"])
            frames.append(fr)
        walls = {k: f["walls"][k][()] for k in f["walls"]}
        diagnostics = {k: f["diagnostics"][k][()] for k in f["diagnostics"]}
    times = np.array([fr["time"] for fr in frames])
    steps = np.array([fr["step"] for fr in frames], dtype=np.int64)
    return Results(meta, times, steps, frames, walls, diagnostics)
