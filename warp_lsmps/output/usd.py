"""USD export of a run (pxr / usd-core): one stage per run, time-sampled, for usdview or Omniverse.

Stage layout (``docs/outputs.md``)::

    /Run                    Xform (default prim); attribute ``warp_lsmps:time`` [s], time-sampled
    /Run/Fluid              Points: points, widths (= l0), primvars pressure [Pa], velocity [m/s]
                            (vector3f), speed [m/s], swirl [m/s] (axisymmetric), stress_<ij> [Pa]
                            and first_normal_stress [Pa] (viscoelastic), kind
    /Run/Walls              Points: the wall nodes (static), widths l0 / 2
    /Run/Surface            BasisCurves (type linear): the surface mesh, widths l0 / 5; primvar
                            pressure [Pa]; with ``revolve`` a Mesh of the surface of revolution

Coordinates: the meridional plane (r, z) and the planar (x, y) both map to (x, 0, z) (so gravity
points along -Z); 3D runs are written as they are. Up axis Z, metersPerUnit 1 (SI). With
``revolve=n`` an axisymmetric run is copied around the z axis at n angles 2 pi k / n (particles
and wall nodes; velocity rotated, u_theta included), and the surface becomes a quad Mesh.

Time: frame k of the run is time code k, and ``timeCodesPerSecond`` = 1 / output interval, so a
player at the stage's rate plays the run in real time; the exact simulated time of each frame is
the time-sampled ``/Run.warp_lsmps:time``. The stage lives in memory and is written after every
frame in full to a temporary file beside ``path`` and renamed over it, so the file on disk is
always a complete, valid stage (``.usdc`` binary by default, ``.usda`` text by its extension).
Cost: every save rewrites all frames so far (fine for the O(100)-frame runs of the cases).
"""

import os

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from ..checkpoint import atomic_path
from .xdmf import STRESS_AXES

__all__ = ["UsdWriter", "USD_FORMATS"]

USD_FORMATS = (".usdc", ".usda", ".usd")


def _vec3f(a: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32).reshape(-1, 3))


def _extent(p: np.ndarray, pad: float) -> Vt.Vec3fArray:
    """Bounding box of points p (N, 3) grown by ``pad`` [m] (USD's ``extent`` of a Boundable)."""
    if len(p) == 0:
        return _vec3f(np.zeros((2, 3)))
    return _vec3f(np.stack([p.min(axis=0) - pad, p.max(axis=0) + pad]))


def _floats(a: np.ndarray) -> Vt.FloatArray:
    return Vt.FloatArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32).ravel())


class UsdWriter:
    """Writes the frames of a run into one USD stage.

    Args:
        path: the stage file (``.usdc``, ``.usda`` or ``.usd``).
        geometry: ``"planar"``, ``"axisymmetric"`` or ``"3d"``.
        l0: particle spacing [m] (point widths).
        output_interval: simulated time between frames [s] (timeCodesPerSecond = 1 / it).
        walls: wall-node positions (Nw, d) [m] (static), or None.
        metadata: flat dict stored as the root layer's customLayerData.
        revolve: number of copies around the axis (axisymmetric only); 0 or None: meridional plane.
        resume_time: continue an existing stage (a restart): frames later than this time [s] are
            removed. None: start a new stage.
    """

    def __init__(self, path: str, *, geometry: str, l0: float, output_interval: float, walls=None, metadata=None, revolve: int | None = None, resume_time: float | None = None):
        if os.path.splitext(path)[1] not in USD_FORMATS:
            raise ValueError(f"USD path must end in one of {USD_FORMATS}; got {path!r}")
        if revolve and geometry != "axisymmetric":
            raise ValueError(f"revolve needs an axisymmetric run; this one is {geometry}")
        if revolve is not None and revolve != 0 and not (isinstance(revolve, (int, np.integer)) and revolve >= 3):
            raise ValueError(f"revolve must be an integer number of angles >= 3 (or 0); got {revolve!r}")
        if not (np.isfinite(output_interval) and output_interval > 0):
            raise ValueError(f"output_interval must be a time > 0 s; got {output_interval!r}")
        self.path, self.geometry, self.l0 = path, geometry, float(l0)
        self.revolve = int(revolve or 0)
        self.angles = 2.0 * np.pi * np.arange(self.revolve) / self.revolve if self.revolve else None
        self.frame = 0
        if resume_time is not None and os.path.exists(path):
            self._resume(resume_time)
            return
        layer = Sdf.Layer.CreateAnonymous(os.path.basename(path))
        self.stage = Usd.Stage.Open(layer)
        st = self.stage
        UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(st, 1.0)
        st.SetTimeCodesPerSecond(1.0 / output_interval)
        st.SetFramesPerSecond(1.0 / output_interval)
        st.SetStartTimeCode(0.0)
        st.SetEndTimeCode(0.0)
        root = UsdGeom.Xform.Define(st, "/Run")
        st.SetDefaultPrim(root.GetPrim())
        root.GetPrim().CreateAttribute("warp_lsmps:time", Sdf.ValueTypeNames.Double).SetCustom(True)
        if metadata:
            layer.customLayerData = {str(k): (v if isinstance(v, (str, float, int, bool)) else str(v)) for k, v in metadata.items()}
        self.fluid = UsdGeom.Points.Define(st, "/Run/Fluid")
        if walls is not None and len(walls):
            w = UsdGeom.Points.Define(st, "/Run/Walls")
            xw = self._revolve_points(self._to_3d(np.asarray(walls)))
            w.CreatePointsAttr(_vec3f(xw))
            w.CreateWidthsAttr(_floats(np.full(len(xw), 0.5 * self.l0)))
            w.CreateExtentAttr(_extent(xw, 0.25 * self.l0))
            w.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.5, 0.5, 0.5)]))
        if geometry != "3d":
            if self.revolve:
                UsdGeom.Mesh.Define(st, "/Run/Surface").CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            else:
                c = UsdGeom.BasisCurves.Define(st, "/Run/Surface")
                c.CreateTypeAttr(UsdGeom.Tokens.linear)
        self.save()

    # ---------------------------------------------------------------- coordinates

    def _to_3d(self, x: np.ndarray) -> np.ndarray:
        """(x, y) or (r, z) -> (x, 0, z); 3D unchanged."""
        if x.shape[1] == 3:
            return x
        return np.column_stack([x[:, 0], np.zeros(len(x)), x[:, 1]])

    def _revolve_points(self, p: np.ndarray) -> np.ndarray:
        """Copies of (r, 0, z) points at every angle (angle-major), or p itself."""
        if not self.revolve:
            return p
        c, s = np.cos(self.angles)[:, None], np.sin(self.angles)[:, None]
        return np.stack([c * p[None, :, 0], s * p[None, :, 0], np.broadcast_to(p[None, :, 2], (self.revolve, len(p)))], -1).reshape(-1, 3)

    def _velocity_3d(self, u: np.ndarray, swirl) -> np.ndarray:
        """(u_a, u_b[, u_c]) -> Cartesian velocity of every (revolved) point."""
        if u.shape[1] == 3:
            return u
        if not self.revolve:  # meridional plane y = 0: e_r = x, e_theta = y
            w = np.zeros(len(u)) if swirl is None else swirl
            return np.column_stack([u[:, 0], w, u[:, 1]])
        c, s = np.cos(self.angles)[:, None], np.sin(self.angles)[:, None]
        ur, uz, ut = u[None, :, 0], u[None, :, 1], swirl[None, :]
        return np.stack([c * ur - s * ut, s * ur + c * ut, np.broadcast_to(uz, (self.revolve, len(u)))], -1).reshape(-1, 3)

    def _tile(self, a: np.ndarray) -> np.ndarray:
        return np.tile(a, self.revolve) if self.revolve else a

    # ---------------------------------------------------------------- frames

    def _primvar(self, prim, name: str, values, type_name=Sdf.ValueTypeNames.FloatArray):
        pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar(name, type_name, UsdGeom.Tokens.vertex)
        pv.Set(values, Usd.TimeCode(self.frame))

    def write_frame(self, fields: dict):
        """Add one frame (the dict of :func:`~warp_lsmps.output.fields.frame_fields`) and save."""
        t = Usd.TimeCode(self.frame)
        self.stage.GetPrimAtPath("/Run").GetAttribute("warp_lsmps:time").Set(float(fields["time"]), t)
        swirl = fields.get("swirl")
        pts = self._revolve_points(self._to_3d(fields["position"]))
        vel = self._velocity_3d(fields["velocity"], swirl)
        self.fluid.GetPointsAttr().Set(_vec3f(pts), t)
        self.fluid.GetWidthsAttr().Set(_floats(np.full(len(pts), self.l0)), t)
        self.fluid.GetExtentAttr().Set(_extent(pts, 0.5 * self.l0), t)
        fp = self.fluid.GetPrim()
        self._primvar(fp, "pressure", _floats(self._tile(fields["pressure"])))
        self._primvar(fp, "velocity", _vec3f(vel), Sdf.ValueTypeNames.Vector3fArray)
        self._primvar(fp, "speed", _floats(np.linalg.norm(vel, axis=1)))
        self._primvar(fp, "kind", Vt.IntArray.FromNumpy(self._tile(fields["kind"]).astype(np.int32)), Sdf.ValueTypeNames.IntArray)
        if swirl is not None and self.geometry == "axisymmetric":
            self._primvar(fp, "swirl", _floats(self._tile(swirl)))
        if "stress" in fields:
            ax = STRESS_AXES[self.geometry]
            for i in range(3):
                for j in range(i, 3):
                    self._primvar(fp, f"stress_{ax[i]}{ax[j]}", _floats(self._tile(fields["stress"][:, i, j])))
            self._primvar(fp, "first_normal_stress", _floats(self._tile(fields["first_normal_stress"])))
        if "surface_position" in fields and len(fields["surface_position"]) >= 2:
            self._write_surface(fields, t)
        self.stage.SetEndTimeCode(float(self.frame))
        self.frame += 1
        self.save()

    def _write_surface(self, fields: dict, t):
        xs = self._to_3d(fields["surface_position"])
        ns = len(xs)
        prim = self.stage.GetPrimAtPath("/Run/Surface")
        if self.revolve:
            mesh = UsdGeom.Mesh(prim)
            n = self.revolve
            k, i = np.meshgrid(np.arange(n), np.arange(ns - 1), indexing="ij")
            k1 = (k + 1) % n
            quads = np.stack([k * ns + i, k1 * ns + i, k1 * ns + i + 1, k * ns + i + 1], -1).reshape(-1, 4)
            ps = self._revolve_points(xs)
            mesh.GetPointsAttr().Set(_vec3f(ps), t)
            mesh.GetExtentAttr().Set(_extent(ps, 0.0), t)
            mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(quads), 4, dtype=np.int32)), t)
            mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(quads.astype(np.int32).ravel()), t)
        else:
            curves = UsdGeom.BasisCurves(prim)
            curves.GetPointsAttr().Set(_vec3f(xs), t)
            curves.GetCurveVertexCountsAttr().Set(Vt.IntArray([ns]), t)
            curves.GetWidthsAttr().Set(_floats(np.full(ns, 0.2 * self.l0)), t)
            curves.GetExtentAttr().Set(_extent(xs, 0.1 * self.l0), t)
        self._primvar(prim, "pressure", _floats(self._tile(fields["surface_pressure"])))

    def save(self):
        """Write the stage to a temporary file beside ``path`` and rename it over ``path``."""
        tmp = atomic_path(self.path)
        try:
            if not self.stage.GetRootLayer().Export(tmp):
                raise OSError(f"USD export to {tmp} failed")
            os.replace(tmp, self.path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    def _resume(self, t_resume: float):
        """Load the stage at ``path`` into memory and drop the frames after ``t_resume``."""
        layer = Sdf.Layer.CreateAnonymous(os.path.basename(self.path))
        layer.TransferContent(Sdf.Layer.OpenAsAnonymous(self.path))  # the file as on disk, not a cached layer
        self.stage = Usd.Stage.Open(layer)
        self.fluid = UsdGeom.Points(self.stage.GetPrimAtPath("/Run/Fluid"))
        self.drop_after(t_resume)

    def drop_after(self, t: float):
        """Remove the frames later than simulated time ``t`` [s] and save (a restart, or a
        time-step cut-back that took the run back to ``t``); the next frame follows the last kept."""
        time_attr = self.stage.GetPrimAtPath("/Run").GetAttribute("warp_lsmps:time")
        codes = time_attr.GetTimeSamples()
        keep = [c for c in codes if time_attr.Get(c) <= t * (1 + 1e-12)]
        self.frame = int(max(keep) + 1) if keep else 0
        for prim in self.stage.Traverse():
            for attr in prim.GetAttributes():
                for c in attr.GetTimeSamples():
                    if c >= self.frame:
                        attr.ClearAtTime(c)
        self.stage.SetEndTimeCode(float(max(self.frame - 1, 0)))
        self.save()

    def close(self):
        self.save()
