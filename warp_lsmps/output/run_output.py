"""All outputs of one run, driven by the solver's step callback.

``RunOutput(sim, folder)`` writes, at every ``output_every`` seconds of simulated time (and at
the start and the end): a frame of ``fields.h5`` (rewriting the ``fields.xmf`` sidecar), a time
sample of ``run.usdc`` (optional) and ``checkpoint.h5`` (optional, planar / axisymmetric). Every
step's diagnostics go into ``fields.h5`` with the next frame::

    out = RunOutput(sim, "runs/tank", output_every=0.05)
    sim.run(1.0, callback=out)
    out.close()
"""

import math
import os

import numpy as np

from .. import checkpoint as ckpt
from .fields import frame_fields, geometry_of, wall_fields
from .hdf5 import Hdf5Writer
from .metadata import run_metadata
from .xdmf import write_xdmf

__all__ = ["RunOutput"]


class RunOutput:
    """Output files of a run in ``folder`` (created if missing).

    Args:
        sim: the Simulation (or Simulation3D) to record.
        folder: output folder.
        output_every: simulated time between frames [s], > 0.
        usd: write the USD stage (needs pxr, from usd-core).
        usd_name: its file name; ``.usdc`` (binary, default) or ``.usda`` (text).
        revolve: copies around the axis in the USD stage (axisymmetric; 0: the meridional plane).
        checkpoint: write ``checkpoint.h5`` with every frame (planar / axisymmetric only).
        resume: continue the files of an earlier run in ``folder`` from ``sim.time`` (a restart):
            later frames are dropped. False: start new files (existing ones are replaced).
    """

    def __init__(self, sim, folder: str, *, output_every: float, usd: bool = True, usd_name: str = "run.usdc", revolve: int = 0, checkpoint: bool = True, resume: bool = False):
        if not (isinstance(output_every, (int, float)) and math.isfinite(output_every) and output_every > 0):
            raise ValueError(f"output_every must be a time > 0 s; got {output_every!r}")
        self.sim, self.folder, self.output_every = sim, folder, float(output_every)
        os.makedirs(folder, exist_ok=True)
        self.h5_path = os.path.join(folder, "fields.h5")
        self.xmf_path = os.path.join(folder, "fields.xmf")
        self.checkpoint_path = os.path.join(folder, "checkpoint.h5") if checkpoint and geometry_of(sim) != "3d" else None
        meta = run_metadata(sim, output_interval=self.output_every)
        resume_time = float(sim.time) if resume else None
        self.h5 = Hdf5Writer(self.h5_path, meta, wall_fields(sim), resume_time=resume_time)
        self.usd = None
        if usd:
            from .usd import UsdWriter

            self.usd = UsdWriter(os.path.join(folder, usd_name), geometry=geometry_of(sim), l0=sim.case.l0, output_interval=self.output_every, walls=sim.walls.x, metadata=meta, revolve=revolve, resume_time=resume_time)
        self.frames = self.h5.frame_count  #: frames in fields.h5 (earlier runs' too, on a resume)
        self.last_frame_step = None
        #: simulated time [s] of the checkpoint this output wrote last (None: none yet)
        self.checkpoint_time = float(sim.time) if (resume and self.checkpoint_path is not None and os.path.exists(self.checkpoint_path)) else None
        self._next = (math.floor(sim.time / self.output_every + 1e-9) + 1) * self.output_every
        if self.frames == 0:
            self.write_frame()

    def __call__(self, sim):
        """Step callback: record the step; write a frame when an output time is reached."""
        self.h5.record_step(sim.diagnostics())
        if sim.time >= self._next * (1 - 1e-9):
            self.write_frame()
            self._next = (math.floor(sim.time / self.output_every + 1e-9) + 1) * self.output_every

    def rewind(self):
        """The run went back in time (a time-step cut-back restored an earlier state,
        :mod:`warp_lsmps.cutback`): drop the frames and diagnostics later than ``sim.time`` from
        ``fields.h5`` and the USD stage, so that the files hold one history, and rewrite the
        checkpoint with the restored state (one the run has passed, so a restart goes on from
        where the run does). The next frame is the first output time after ``sim.time``."""
        t = float(self.sim.time)
        self.h5.drop_after(t)
        write_xdmf(self.h5_path, self.xmf_path)
        if self.usd is not None:
            self.usd.drop_after(t)
        self.frames = self.h5.frame_count
        self.last_frame_step = None
        if self.checkpoint_path is not None and self.checkpoint_time is not None and self.checkpoint_time > t * (1 + 1e-12):
            ckpt.save(self.sim, self.checkpoint_path)
            self.checkpoint_time = t
        self._next = (math.floor(t / self.output_every + 1e-9) + 1) * self.output_every

    def report(self) -> dict:
        """The case's errors against theory (empty where it has none or it fails)."""
        rep = getattr(self.sim.case, "report", None)
        if rep is None:
            return {}
        try:
            return {k: v for k, v in rep(self.sim).items() if isinstance(v, (int, float, np.integer, np.floating))}
        except Exception:  # a report must never stop a run's output
            return {}

    def write_frame(self, *, checkpoint: bool = True, failure: str | None = None):
        """Write the current state as a frame of every output file (and the checkpoint, unless
        ``checkpoint=False``). ``failure``: the frame is the diagnostic frame of a failed run, and
        carries the message as its ``failure`` attribute in ``fields.h5``."""
        fields = frame_fields(self.sim)
        self.h5.write_frame(fields, self.report(), failure=failure)
        write_xdmf(self.h5_path, self.xmf_path)
        if self.usd is not None:
            self.usd.write_frame(fields)
        if checkpoint and self.checkpoint_path is not None:
            ckpt.save(self.sim, self.checkpoint_path)
            self.checkpoint_time = float(self.sim.time)
        self.frames += 1
        self.last_frame_step = self.sim.steps

    def close(self, complete: bool = True, *, failure: str | None = None, final_frame: bool = True):
        """Write the final state if it is not a frame yet; mark the results complete.

        Args:
            complete: mark ``fields.h5`` complete (the run reached its end time).
            failure: the run failed with this message: the final frame is a diagnostic frame
                (``fields.h5`` and the USD stage, attribute ``failure``) and the checkpoint is not
                rewritten, so ``checkpoint.h5`` stays that of the last good output frame.
            final_frame: False to write no final frame at all (the state may be inconsistent,
                e.g. after an interrupt in the middle of a step).
        """
        if final_frame and self.last_frame_step != self.sim.steps:
            self.write_frame(checkpoint=failure is None, failure=failure)
        self.h5.close(complete=complete, failure=failure)
        write_xdmf(self.h5_path, self.xmf_path)
        if self.usd is not None:
            self.usd.close()
