"""Scene signed-distance field for the placement collision constraint (paper Sec. III-C).

A :class:`SceneSDF` is a discrete, truncated signed-distance grid of the environment, built
from the partial-view world cloud ``Z_E`` of the other objects, the table height and the camera
position, and queried with differentiable trilinear interpolation (torch autograd).

Occupancy (what counts as solid), all of it conservative for a single partial view:

* the table: the exact half-space below ``table_height``, combined into :meth:`SceneSDF.query`
  (``include_table=True``, the default) rather than stored in the grid, so the environment
  objects' own distance field is available too (``include_table=False``: a placed object rests
  on the table, only its clearance to the other objects counts). Inside distances treat the
  table as solid (an object's inside ends at the table top, not below it);
* every voxel holding an observed point of ``Z_E`` (points closer than
  ``min_height_above_table`` to the table are table noise and skipped);
* camera shadows (when the camera origin is given): a depth camera sees only the first surface
  along each ray, so everything on the ray from the camera *beyond* an observed point is
  unknown. Any hidden point of an object lies on such a ray (the segment from the camera to it
  crosses the visible surface first), so marking each ray from its observed point down to the
  table (or at most ``max_shadow_length`` when the ray does not descend) covers every hidden
  object volume. It may also cover free space behind objects: that is the conservative choice,
  a placement there could hit an unseen part;
* columns (``fill_columns``): each observed point also occupies the vertical column from the
  table up to it. Objects rest on the table, so the column under a visible surface point is
  solid or an overhang; this closes the small gaps between diverging shadow rays and is the
  only fill used when no camera origin is known (and for :meth:`SceneSDF.add_object`).

Signed distance: positive outside, negative inside, from two truncated Euclidean distance
transforms (separable, exact up to the truncation) of the occupancy and of its complement,
shifted by half a voxel so that the zero crossing lies on the faces of occupied voxels.
Distances are truncated at ``truncation_outside`` (outside) and ``truncation_inside``
(inside): far from every object the field is flat, which the collision constraints
(thresholds of a few cm) never notice, and the truncation bounds the window that
:meth:`SceneSDF.add_object` must recompute, which keeps the incremental update exact and fast.

Frames: world frame (robot base), metres. Grid index ``(i, j, k)`` has its voxel centre at
``origin + (i, j, k) * voxel_size``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from app.errors import InputError
from app.planning.costs import transform_points

__all__ = ["SDFConfig", "SceneSDF"]


#: How far behind its observed points an object's unseen side is taken to reach (m, along the
#: camera rays): a carried object is checked, and a moved one marked, with it.
HIDDEN_DEPTH_M = 0.06


@dataclass(frozen=True)
class SDFConfig:
    """Settings of :class:`SceneSDF` (world frame, metres).

    Attributes:
        voxel_size: grid resolution. 1 cm with trilinear interpolation keeps a full build near
            half a second and an incremental object update well under 20 ms on 2 cores.
        xy_min, xy_max: the workspace box in world x/y covered by the grid.
        z_below_table, z_above_table: the grid's z extent relative to the table height.
        truncation_outside: distances outside objects are capped here (positive).
        truncation_inside: distances inside objects are capped here (negative side).
        fill_columns: fill the column from the table up to each observed point.
        max_shadow_length: length of a camera shadow ray that does not reach the table.
        min_height_above_table: observed points lower than this above the table are ignored
            (table noise left in ``Z_E``).
    """

    voxel_size: float = 0.01
    xy_min: tuple[float, float] = (0.1, -0.8)
    xy_max: tuple[float, float] = (1.3, 0.8)
    z_below_table: float = 0.05
    z_above_table: float = 0.6
    truncation_outside: float = 0.14
    truncation_inside: float = 0.05
    fill_columns: bool = True
    max_shadow_length: float = 0.6
    min_height_above_table: float = 0.005

    def __post_init__(self) -> None:
        positive = {
            "voxel_size": self.voxel_size,
            "z_below_table": self.z_below_table,
            "z_above_table": self.z_above_table,
            "truncation_outside": self.truncation_outside,
            "truncation_inside": self.truncation_inside,
            "max_shadow_length": self.max_shadow_length,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"sdf.{name}", f"must be a finite number > 0, got {value}")
        for i, axis in enumerate("xy"):
            if not self.xy_min[i] + 2 * self.voxel_size <= self.xy_max[i]:
                raise InputError(
                    f"sdf.xy_min[{i}]",
                    f"workspace {axis} min {self.xy_min[i]} must be at least two voxels below "
                    f"max {self.xy_max[i]}",
                )
        if not self.min_height_above_table >= 0.0:
            raise InputError("sdf.min_height_above_table", "must be >= 0")


def _check_points(points: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(name, f"expected an (N, 3) array of world points, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(name, "contains NaN or infinite coordinates; drop invalid points first")
    return arr


class SceneSDF:
    """Truncated signed-distance grid of a table scene; see the module docstring.

    Build with :meth:`build`. Attributes (read-only by convention):

    * ``origin``: ``(3,)`` world position of the centre of voxel ``(0, 0, 0)``.
    * ``voxel_size``: metres.
    * ``shape``: ``(X, Y, Z)`` voxel counts.
    * ``table_height``: world z of the table top.
    * ``config``: the :class:`SDFConfig`.
    """

    def __init__(
        self,
        occupancy: np.ndarray,
        origin: np.ndarray,
        table_height: float,
        config: SDFConfig,
    ) -> None:
        """Wrap an occupancy grid ``(X, Y, Z)`` bool and compute its full SDF.

        Prefer :meth:`build`; this constructor is for grids made elsewhere (and :meth:`rebuilt`).
        """
        occ = np.ascontiguousarray(occupancy, dtype=bool)
        if occ.ndim != 3 or min(occ.shape) < 2:
            raise InputError("occupancy", f"expected an (X, Y, Z) grid, >= 2 each, got {occ.shape}")
        self.config = config
        self.voxel_size = float(config.voxel_size)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3).copy()
        self.shape = tuple(int(n) for n in occ.shape)
        self.table_height = float(table_height)
        # First voxel layer above the table top (centres below it are table).
        self._k_table = round((self.table_height - self.origin[2]) / self.voxel_size + 0.5)
        self._occ = occ.copy()
        self._occ[:, :, : self._k_table] = False  # the table is the exact plane, not voxels
        self._d_out = self._edt_out(self._occ)
        self._d_in = self._edt_in(self._with_table(self._occ, 0))
        self._sdf = np.empty(self.shape, dtype=np.float64)
        self._compose((slice(None),) * 3)
        # Shares memory with self._sdf: in-place local updates are visible to queries.
        self._sdf_t = torch.from_numpy(self._sdf)
        # (1, 1, Z, Y, X) view for grid_sample, whose coordinates are ordered (x, y, z).
        self._vol = self._sdf_t.permute(2, 1, 0)[None, None]
        # The box of voxel centres and the map of world points into grid_sample's [-1, 1].
        lo = torch.from_numpy(self.origin.copy())
        hi = lo + (torch.tensor(self.shape, dtype=torch.float64) - 1.0) * self.voxel_size
        self._box = (lo, hi)
        self._to_unit = 2.0 / (hi - lo)

    # ----------------------------------------------------------------------------------------
    # Construction
    # ----------------------------------------------------------------------------------------

    @classmethod
    def build(
        cls,
        points_world: np.ndarray,
        table_height: float,
        camera_origin: np.ndarray | None = None,
        config: SDFConfig | None = None,
    ) -> SceneSDF:
        """The SDF of a scene from one partial view.

        Args:
            points_world: ``(M, 3)`` observed environment points ``Z_E`` (world); may be empty.
            table_height: world z of the table top (table normal = +z).
            camera_origin: ``(3,)`` camera position in the world (translation of
                ``T_world_camera``); enables shadow marking. None: columns only.
            config: grid settings.

        Points outside the grid box are ignored: choose ``config`` bounds that cover the
        workspace.
        """
        config = config or SDFConfig()
        points = _check_points(points_world, "Z_E")
        h = float(table_height)
        if not math.isfinite(h):
            raise InputError("table_height", f"must be a finite world z, got {table_height}")
        vs = config.voxel_size
        nz_below = max(1, math.ceil(config.z_below_table / vs))
        nz_above = max(1, math.ceil(config.z_above_table / vs))
        nx = math.ceil((config.xy_max[0] - config.xy_min[0]) / vs) + 1
        ny = math.ceil((config.xy_max[1] - config.xy_min[1]) / vs) + 1
        # Voxel centres at h +- vs/2, ...: a voxel face lies on the table top.
        origin = np.array(
            [config.xy_min[0], config.xy_min[1], h - (nz_below - 0.5) * vs], dtype=np.float64
        )
        shape = (nx, ny, nz_below + nz_above)
        occ = np.zeros(shape, dtype=bool)
        sdf_geom = _Geometry(origin, vs, shape, h, nz_below)
        points = points[points[:, 2] >= h + config.min_height_above_table]
        if points.shape[0]:
            sdf_geom.mark_points(occ, points)
            if config.fill_columns:
                sdf_geom.mark_columns(occ, points)
            if camera_origin is not None:
                cam = np.asarray(camera_origin, dtype=np.float64).reshape(-1)
                if cam.shape != (3,) or not np.all(np.isfinite(cam)):
                    raise InputError(
                        "camera_origin", f"expected a finite world (3,) position, got {cam}"
                    )
                sdf_geom.mark_shadows(occ, points, cam, config.max_shadow_length)
        return cls(occ, origin, h, config)

    def rebuilt(self) -> SceneSDF:
        """A new SDF with every distance recomputed from this grid's current occupancy."""
        return SceneSDF(self._occ, self.origin, self.table_height, self.config)

    def copy(self) -> SceneSDF:
        """An independent copy (the arrays copied, nothing recomputed): equal to :meth:`rebuilt`
        and much cheaper; :meth:`add_object` on the copy leaves this SDF as it is."""
        out = object.__new__(SceneSDF)
        out.__dict__.update(self.__dict__)
        out.origin = self.origin.copy()
        out._occ = self._occ.copy()
        out._d_out = self._d_out.copy()
        out._d_in = self._d_in.copy()
        out._sdf = self._sdf.copy()
        out._sdf_t = torch.from_numpy(out._sdf)
        out._vol = out._sdf_t.permute(2, 1, 0)[None, None]
        return out

    # ----------------------------------------------------------------------------------------
    # Accessors
    # ----------------------------------------------------------------------------------------

    @property
    def grid(self) -> torch.Tensor:
        """``(X, Y, Z)`` float64 signed distances at the voxel centres (shares memory)."""
        return self._sdf_t

    @property
    def outside_distance(self) -> torch.Tensor:
        """``(X, Y, Z)`` float64: the distance of each voxel centre to the nearest occupied voxel
        centre (0 at occupied voxels; the table is not a voxel), exact up to
        ``config.truncation_outside``, which caps it (shares memory)."""
        return torch.from_numpy(self._d_out)

    @property
    def occupancy(self) -> np.ndarray:
        """``(X, Y, Z)`` bool occupancy (a copy)."""
        return self._occ.copy()

    def occupied_points(self, min_height: float = 0.0) -> np.ndarray:
        """``(M, 3)`` world centres of occupied voxels above ``table_height + min_height``.

        Observed points, their shadows and added objects: the conservative scene occupancy
        to hand to :func:`app.planning.place_starts.place_starts`.
        """
        idx = np.argwhere(self._occ)
        centres = self.origin + idx * self.voxel_size
        return centres[centres[:, 2] > self.table_height + min_height]

    # ----------------------------------------------------------------------------------------
    # Query
    # ----------------------------------------------------------------------------------------

    def query(self, points: torch.Tensor, include_table: bool = True) -> torch.Tensor:
        """Signed distance at world points, differentiable with respect to them.

        Args:
            points: ``(B, P, 3)`` or ``(P, 3)`` world points (any float dtype, any grad state).
            include_table: combine with the table plane (the default). False gives the distance
                to the environment objects alone (for a placed object, which rests on the table).

        Returns:
            ``(B, P)`` or ``(P,)`` signed distances in metres (positive = free), the points'
            dtype. Inside the grid: trilinear interpolation of :attr:`grid`. Outside it: the
            value at the nearest point of the grid box plus the distance to the box. With
            ``include_table``, combined (min) with the exact table half-space
            ``z - table_height``; the grid itself holds the objects only (for distances outside
            them; inside distances treat the table as solid too).
        """
        if not isinstance(points, torch.Tensor):
            points = torch.as_tensor(np.asarray(points, dtype=np.float64))
        if points.ndim not in (2, 3) or points.shape[-1] != 3:
            raise InputError("points", f"expected (P, 3) or (B, P, 3), got {tuple(points.shape)}")
        out_shape = points.shape[:-1]
        p = points.reshape(-1, 3).to(torch.float64)
        lo, hi = self._box
        # Trilinear interpolation (grid_sample's 5-D "bilinear"), corners aligned to centres;
        # "border" padding reads a point outside the box at the box's nearest point.
        coords = (p - lo) * self._to_unit - 1.0
        val = torch.nn.functional.grid_sample(
            self._vol,
            coords.view(1, 1, 1, -1, 3),
            mode="bilinear",
            padding_mode="border",
            align_corners=True,
        ).view(-1)
        outside = torch.nonzero(coords.detach().abs().amax(-1) > 1.0).squeeze(-1)
        if outside.numel():
            # Outside the box (few points, e.g. arm spheres near the base): add the distance
            # to it, computed for those points only.
            po = p[outside]
            dist = torch.linalg.vector_norm(po - torch.maximum(torch.minimum(po, hi), lo), dim=-1)
            val = val.index_add(0, outside, dist)
        if include_table:
            val = torch.minimum(val, p[:, 2] - self.table_height)
        return val.reshape(out_shape).to(points.dtype)

    def query_transformed(
        self, *pairs: tuple[torch.Tensor, torch.Tensor]
    ) -> tuple[torch.Tensor, ...]:
        """Distances to the environment objects (:meth:`query` with ``include_table=False``) at
        rigidly moved points, one ``(B, P)`` result per pair ``(T (B, 4, 4), local (B, P, 3)
        or (P, 3))`` (the points ``T @ local``; ``T`` None: ``local (B, P, 3)`` are world
        points), all looked up in one interpolation.

        Differentiable with respect to every ``T`` and ``local`` (:class:`_MovedDistance`): the
        same gradient as :meth:`query` of the moved points, computed only for the points whose
        incoming gradient is not zero. The solver's constraint penalties give most points none
        (an inequality far from active has a flat penalty), so the backward visits a few
        percent of them.
        """
        flat = [t for pair in pairs for t in pair]
        return _MovedDistance.apply(self, *flat)

    # ----------------------------------------------------------------------------------------
    # Incremental update
    # ----------------------------------------------------------------------------------------

    def add_object(self, points: np.ndarray) -> None:
        """Add a (placed) object's points ``(K, 3)`` (world) to the scene, updating locally.

        The object's voxels and the columns under them (down to the table) become occupied.
        Only a window around the new voxels is recomputed: adding occupancy only lowers
        outside distances, and only within ``truncation_outside`` of the new voxels (exactly:
        new = min(old, distance to the new voxels)); inside distances change only within
        ``truncation_inside``, recomputed on a crop padded by that much again so the truncated
        values are exact. The result equals :meth:`rebuilt` up to float rounding.
        """
        pts = _check_points(points, "points")
        h = self.table_height
        pts = pts[pts[:, 2] >= h + self.config.min_height_above_table]
        if pts.shape[0] == 0:
            return
        vs = self.voxel_size
        nz_below = self._k_table
        geom = _Geometry(self.origin, vs, self.shape, h, nz_below)
        idx = geom.index(pts)
        idx = idx[geom.inside(idx)]
        if idx.shape[0] == 0:
            return
        lo = idx.min(axis=0)
        lo[2] = min(lo[2], nz_below)
        hi = idx.max(axis=0) + 1
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        new_local = np.zeros(tuple(int(b - a) for a, b in zip(lo, hi, strict=True)), dtype=bool)
        rel = idx - lo
        new_local[rel[:, 0], rel[:, 1], rel[:, 2]] = True
        # Columns: from the table up to the highest new voxel of each (x, y).
        top = np.full(new_local.shape[:2], -1, dtype=np.int64)
        np.maximum.at(top, (rel[:, 0], rel[:, 1]), rel[:, 2])
        zr = np.arange(new_local.shape[2])
        new_local |= (zr[None, None, :] <= top[:, :, None]) & (top[:, :, None] >= 0)
        new_local &= ~self._occ[box]
        if not new_local.any():
            return
        self._occ[box] |= new_local

        # Outside distances: min(old, distance to the new voxels) in the window box + T_out.
        pad_out = math.ceil(self.config.truncation_outside / vs) + 1
        w_out = self._window(lo, hi, pad_out)
        new_in_w = np.zeros(tuple(s.stop - s.start for s in w_out), dtype=bool)
        off = [box[a].start - w_out[a].start for a in range(3)]
        new_in_w[
            off[0] : off[0] + new_local.shape[0],
            off[1] : off[1] + new_local.shape[1],
            off[2] : off[2] + new_local.shape[2],
        ] = new_local
        np.minimum(self._d_out[w_out], self._edt_out(new_in_w), out=self._d_out[w_out])

        # Inside distances: exact recompute in box + T_in from a crop padded by T_in again.
        pad_in = math.ceil(self.config.truncation_inside / vs) + 1
        w_in = self._window(lo, hi, pad_in)
        crop = self._window(lo, hi, 2 * pad_in)
        inner = tuple(
            slice(w_in[a].start - crop[a].start, w_in[a].stop - crop[a].start) for a in range(3)
        )
        self._d_in[w_in] = self._edt_in(self._with_table(self._occ[crop], crop[2].start), inner)

        self._compose(_union(w_out, w_in))

    def marks(
        self,
        points: np.ndarray,
        *,
        columns: bool = True,
        camera_origin: np.ndarray | None = None,
        shadow_length: float | None = None,
    ) -> np.ndarray:
        """``(X, Y, Z)`` bool: the voxels that :meth:`build` marks occupied for ``points`` ``(N,
        3)`` (world) on this grid: their voxels, the columns under them (``columns``) and, with
        ``camera_origin`` ``(3,)``, their camera shadows (each ray at most ``shadow_length``,
        default ``max_shadow_length``, and down to the table). Points lower than
        ``min_height_above_table`` are skipped, as in :meth:`build`; the table layers stay free."""
        pts = _check_points(points, "points")
        out = np.zeros(self.shape, dtype=bool)
        pts = pts[pts[:, 2] >= self.table_height + self.config.min_height_above_table]
        if pts.shape[0] == 0:
            return out
        geom = _Geometry(self.origin, self.voxel_size, self.shape, self.table_height, self._k_table)
        geom.mark_points(out, pts)
        if columns:
            geom.mark_columns(out, pts)
        if camera_origin is not None:
            cam = np.asarray(camera_origin, dtype=np.float64).reshape(3)
            length = self.config.max_shadow_length if shadow_length is None else shadow_length
            geom.mark_shadows(out, pts, cam, float(length))
        out[:, :, : self._k_table] = False
        return out

    def update_region(self, lo: np.ndarray, occupancy: np.ndarray) -> None:
        """Replace the occupancy of the box of voxels ``[lo, lo + occupancy.shape)`` (``lo``
        ``(3,)`` int) by ``occupancy`` (bool, voxels may turn free or occupied) and recompute the
        field locally and exactly: with truncated distances a voxel's values depend only on the
        voxels within the truncation distance, so the outside (inside) distances are recomputed
        in the changed voxels' box padded by ``truncation_outside`` (``truncation_inside``), each
        from a crop padded by as much again. The result equals :meth:`rebuilt` up to float
        rounding. The table layers stay free (the table is the exact plane)."""
        lo = np.asarray(lo, dtype=np.int64).reshape(3)
        occ = np.asarray(occupancy, dtype=bool)
        if occ.ndim != 3:
            raise InputError("occupancy", f"expected an (a, b, c) box of voxels, got {occ.shape}")
        hi = lo + np.asarray(occ.shape)
        if np.any(lo < 0) or np.any(hi > np.asarray(self.shape)):
            raise InputError(
                "lo", f"box {lo.tolist()}..{hi.tolist()} is outside the grid {self.shape}"
            )
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        occ = occ.copy()
        occ[:, :, : max(0, self._k_table - int(lo[2]))] = False
        changed = np.argwhere(occ != self._occ[box])
        if changed.shape[0] == 0:
            return
        only_added = bool(occ[tuple(changed.T)].all())
        self._occ[box] = occ
        c_lo = lo + changed.min(axis=0)
        c_hi = lo + changed.max(axis=0) + 1
        vs = self.voxel_size
        windows = []
        if only_added:
            # Adding occupancy only lowers outside distances: min(old, distance to the new
            # voxels), in the window alone (no second pad), as add_object does.
            pad = math.ceil(self.config.truncation_outside / vs) + 1
            w = self._window(c_lo, c_hi, pad)
            new_w = np.zeros(tuple(sl.stop - sl.start for sl in w), dtype=bool)
            rel = lo + changed - np.array([sl.start for sl in w])
            new_w[rel[:, 0], rel[:, 1], rel[:, 2]] = True
            np.minimum(self._d_out[w], self._edt_out(new_w), out=self._d_out[w])
            windows.append(w)
        for trunc, edt, table in (
            (self.config.truncation_outside, self._edt_out, False),
            (self.config.truncation_inside, self._edt_in, True),
        ):
            if only_added and not table:
                continue
            pad = math.ceil(trunc / vs) + 1
            w = self._window(c_lo, c_hi, pad)
            crop = self._window(c_lo, c_hi, 2 * pad)
            occ_crop = self._occ[crop]
            inner = tuple(
                slice(w[a].start - crop[a].start, w[a].stop - crop[a].start) for a in range(3)
            )
            d = edt(self._with_table(occ_crop, crop[2].start) if table else occ_crop, inner)
            (self._d_in if table else self._d_out)[w] = d
            windows.append(w)
        self._compose(_union(*windows))

    # ----------------------------------------------------------------------------------------
    # Internals
    # ----------------------------------------------------------------------------------------

    def _window(self, lo: np.ndarray, hi: np.ndarray, pad: int) -> tuple[slice, slice, slice]:
        return tuple(
            slice(max(0, int(lo[a]) - pad), min(self.shape[a], int(hi[a]) + pad)) for a in range(3)
        )

    def _with_table(self, occ: np.ndarray, k0: int) -> np.ndarray:
        """``occ`` (a crop starting at z layer ``k0``) with the layers below the table solid."""
        solid = occ.copy()
        solid[:, :, : max(0, self._k_table - k0)] = True
        return solid

    def _edt_out(self, occ: np.ndarray, box: tuple[slice, ...] | None = None) -> np.ndarray:
        """Distance (m) of each voxel centre of ``box`` (default: all of ``occ``) to the nearest
        occupied centre of ``occ``, truncated at ``truncation_outside``."""
        return self._truncated(occ, self.config.truncation_outside, box)

    def _edt_in(self, occ: np.ndarray, box: tuple[slice, ...] | None = None) -> np.ndarray:
        """Distance (m) of each voxel centre of ``box`` to the nearest free centre, truncated at
        ``truncation_inside``."""
        return self._truncated(~occ, self.config.truncation_inside, box)

    def _truncated(self, mask: np.ndarray, t: float, box: tuple[slice, ...] | None) -> np.ndarray:
        vs = self.voxel_size
        sq = _squared_distance(mask, math.ceil(t / vs), box)
        return np.minimum(np.sqrt(sq, dtype=np.float64) * vs, t)

    def _compose(self, window: tuple[slice, slice, slice] | None) -> None:
        w = window if window is not None else (slice(None),) * 3
        half = 0.5 * self.voxel_size
        self._sdf[w] = np.where(self._occ[w], half - self._d_in[w], self._d_out[w] - half)


def _union(a: tuple[slice, ...], b: tuple[slice, ...]) -> tuple[slice, ...]:
    return tuple(
        slice(min(sa.start, sb.start), max(sa.stop, sb.stop)) for sa, sb in zip(a, b, strict=True)
    )


def _squared_distance(
    mask: np.ndarray, reach: int, box: tuple[slice, ...] | None = None
) -> np.ndarray:
    """Squared distance (in voxels) from each voxel centre of ``box`` (slices into ``mask``,
    default all of it) to the nearest set voxel of the bool grid ``mask`` ``(X, Y, Z)``: exact
    where the distance is at most ``reach`` voxels, some value above ``reach**2`` elsewhere.

    Separable, as an exact Euclidean distance transform is: the 1-D distance along x, then along
    y and along z the minimum over offsets ``|s| <= reach`` of the previous pass plus ``s**2``.
    A nearest voxel within ``reach`` differs by at most ``reach`` along each axis, so limiting
    the offsets loses no distance that the truncation keeps, and each pass needs only the box's
    rows of the axes already passed: a local update computes its window from the padded crop
    without the crop's own distances (2-4x faster than ``scipy.ndimage.distance_transform_edt``
    of the crop). Returns an integer array of the box's shape.
    """
    box = box or (slice(None),) * 3
    far = reach + 1
    # int16 holds three squared axis distances up to ``far`` while far <= 104.
    dtype = np.int16 if 3 * far * far < np.iinfo(np.int16).max else np.int32
    n0 = mask.shape[0]
    # Pass 1: the nearest set voxel before and after along x, from running max / min indices.
    idx = np.int16 if 2 * (n0 + far) < np.iinfo(np.int16).max else np.int32
    i = np.arange(n0, dtype=idx)[:, None, None]
    before = np.maximum.accumulate(np.where(mask, i, idx(-far - n0)), axis=0)
    after = np.minimum.accumulate(np.where(mask, i, idx(far + n0))[::-1], axis=0)[::-1]
    d = np.minimum(i - before, after - i)[box[0]]
    np.minimum(d, far, out=d)
    f = d.astype(dtype)
    np.multiply(f, f, out=f)
    for ax in (1, 2):
        n = f.shape[ax]
        s0, s1, _ = box[ax].indices(n)
        shape = tuple(s1 - s0 if a == ax else f.shape[a] for a in range(3))
        g = np.full(shape, 3 * far * far, dtype=dtype)
        tmp = np.empty_like(g)
        for s in range(-reach, reach + 1):
            lo, hi = max(s0 + s, 0), min(s1 + s, n)
            if lo >= hi:
                continue
            src = [slice(None)] * 3
            dst = [slice(None)] * 3
            src[ax], dst[ax] = slice(lo, hi), slice(lo - s - s0, hi - s - s0)
            t = tmp[tuple(dst)]
            np.add(f[tuple(src)], dtype(s * s), out=t)
            np.minimum(g[tuple(dst)], t, out=g[tuple(dst)])
        f = g
    return f


class _Geometry:
    """Index arithmetic and occupancy marking of a grid (internal)."""

    def __init__(
        self, origin: np.ndarray, vs: float, shape: tuple[int, ...], h: float, nz_below: int
    ) -> None:
        self.origin = origin
        self.vs = vs
        self.shape = np.asarray(shape)
        self.h = h
        self.k_table = nz_below  # first voxel layer above the table top

    def index(self, points: np.ndarray) -> np.ndarray:
        """Voxel indices ``(N, 3)`` int64 of world points ``(N, 3)`` (nearest centre)."""
        return np.floor((points - self.origin) / self.vs + 0.5).astype(np.int64)

    def inside(self, idx: np.ndarray) -> np.ndarray:
        return np.all((idx >= 0) & (idx < self.shape), axis=1)

    def mark_points(self, occ: np.ndarray, points: np.ndarray) -> None:
        idx = self.index(points)
        idx = idx[self.inside(idx)]
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True

    def mark_columns(self, occ: np.ndarray, points: np.ndarray) -> None:
        idx = self.index(points)
        idx = idx[self.inside(idx)]
        if idx.shape[0] == 0:
            return
        top = np.full(occ.shape[:2], -1, dtype=np.int64)
        np.maximum.at(top, (idx[:, 0], idx[:, 1]), idx[:, 2])
        z = np.arange(occ.shape[2])
        occ |= z[None, None, :] <= top[:, :, None]

    def mark_shadows(
        self, occ: np.ndarray, points: np.ndarray, camera: np.ndarray, max_length: float
    ) -> None:
        """Mark the ray beyond each point (away from ``camera``) down to the table."""
        # One ray per distinct half-voxel cell: keeps coverage, drops duplicate work.
        cell = np.floor(points / (0.5 * self.vs)).astype(np.int64)
        _, first = np.unique(cell, axis=0, return_index=True)
        pts = points[first]
        d = pts - camera
        norm = np.linalg.norm(d, axis=1)
        keep = norm > 1e-9
        pts, d = pts[keep], d[keep] / norm[keep, None]
        descending = d[:, 2] < -1e-9
        length = np.full(pts.shape[0], max_length)
        length[descending] = np.minimum(
            (pts[descending, 2] - self.h) / -d[descending, 2], max_length
        )
        step = 0.5 * self.vs
        n_steps = np.ceil(length / step).astype(np.int64) + 1
        budget = 2_000_000
        start = 0
        while start < pts.shape[0]:
            # Chunk so the sample array stays bounded.
            csum = np.cumsum(n_steps[start:])
            stop = start + max(1, int(np.searchsorted(csum, budget)))
            p, dd, ns, ln = pts[start:stop], d[start:stop], n_steps[start:stop], length[start:stop]
            ray = np.repeat(np.arange(p.shape[0]), ns)
            offs = np.arange(ray.shape[0]) - np.repeat(np.cumsum(ns) - ns, ns)
            t = np.minimum(offs * step, ln[ray])
            samples = p[ray] + t[:, None] * dd[ray]
            self.mark_points(occ, samples)
            start = stop


class _MovedDistance(torch.autograd.Function):
    """:meth:`SceneSDF.query_transformed`: the forward without a graph, the backward only
    through the points with a non-zero incoming gradient (their distance's gradient ``g``
    recomputed by :meth:`SceneSDF.query` on those points alone, every pair's in one lookup);
    from it ``dL/dt = sum g``, ``dL/dR = sum g local^T`` per row and ``dL/dlocal = R^T g``."""

    @staticmethod
    def forward(ctx, sdf: SceneSDF, *flat: torch.Tensor) -> tuple[torch.Tensor, ...]:
        Ts, locals_ = flat[0::2], flat[1::2]
        world = [
            loc.detach() if T is None else transform_points(T.detach(), loc.detach())
            for T, loc in zip(Ts, locals_, strict=True)
        ]
        sizes = [w.shape[0] * w.shape[1] for w in world]
        d = sdf.query(torch.cat([w.reshape(-1, 3) for w in world], 0), include_table=False)
        ctx.sdf = sdf
        ctx.save_for_backward(*flat, *world)
        return tuple(
            part.reshape(w.shape[:2]) for part, w in zip(d.split(sizes), world, strict=True)
        )

    @staticmethod
    def backward(ctx, *grads: torch.Tensor | None):
        saved = ctx.saved_tensors
        n = len(grads)
        flat, world = saved[: 2 * n], saved[2 * n :]
        # The points with an incoming gradient, of every pair that needs one.
        picked: list[tuple[int, torch.Tensor]] = []
        for i, grad in enumerate(grads):
            T = flat[2 * i]
            need_T = ctx.needs_input_grad[1 + 2 * i] and T is not None
            if grad is not None and (need_T or ctx.needs_input_grad[2 + 2 * i]):
                idx = torch.nonzero(grad.reshape(-1)).squeeze(1)
                if idx.numel():
                    picked.append((i, idx))
        g_of: dict[int, torch.Tensor] = {}
        if picked:
            # One lookup for all of them: each point's gradient is its own.
            pts = torch.cat([world[i].reshape(-1, 3)[idx] for i, idx in picked], 0)
            weights = torch.cat([grads[i].reshape(-1)[idx] for i, idx in picked], 0)
            with torch.enable_grad():
                pts.requires_grad_(True)
                val = ctx.sdf.query(pts, include_table=False)
                (g_all,) = torch.autograd.grad(val, pts, weights)
            g_of = dict(
                zip(
                    [i for i, _ in picked],
                    g_all.split([idx.numel() for _, idx in picked]),
                    strict=True,
                )
            )
        idx_of = dict(picked)
        out: list[torch.Tensor | None] = [None]
        for i in range(n):
            T, local, w = flat[2 * i], flat[2 * i + 1], world[i]
            B, P = w.shape[:2]
            need_T, need_local = ctx.needs_input_grad[1 + 2 * i], ctx.needs_input_grad[2 + 2 * i]
            need_T = need_T and T is not None
            g_T = torch.zeros(T.shape, dtype=T.dtype) if need_T else None
            g_local = torch.zeros(local.shape, dtype=local.dtype) if need_local else None
            if i in g_of:
                g, idx = g_of[i], idx_of[i]
                if T is None:  # world points: their own gradient
                    g_local.view(-1, 3).index_add_(0, idx, g)
                    out += [None, g_local]
                    continue
                rows = torch.div(idx, P, rounding_mode="floor")
                cols = idx - rows * P
                loc = local[cols] if local.ndim == 2 else local[rows, cols]
                if need_T:
                    g_T[:, :3, 3] = torch.zeros(B, 3, dtype=g.dtype).index_add_(0, rows, g)
                    g_R = torch.zeros(B, 3, 3, dtype=g.dtype)
                    g_T[:, :3, :3] = g_R.index_add_(0, rows, g[:, :, None] * loc[:, None, :])
                if need_local:
                    g_l = torch.einsum("kij,ki->kj", T[rows, :3, :3], g)
                    if local.ndim == 2:
                        g_local.index_add_(0, cols, g_l)
                    else:
                        g_local.view(-1, 3).index_add_(0, idx, g_l)
            out += [g_T, g_local]
        return tuple(out)
