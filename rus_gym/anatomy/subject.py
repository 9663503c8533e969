"""Subjects: the object every consumer reads (surface, keypoints, label volumes), built and cached.

A :class:`Subject` holds

* ``heightmap`` — skin height above the couch on a 2 mm grid (body frame; MuJoCo hfield, depth camera);
* ``surface_vertices`` / ``surface_faces`` — the upper (visible) skin surface as a triangle mesh, the
  height map triangulated on a 4 mm grid where the body lies (the posterior side rests on the couch);
* ``keypoints`` — COCO-17 in the body frame: the skin point vertically above each joint centre, which
  is what a 2-D keypoint detector plus a depth camera returns (Tang et al. 2024, 2.2.1: shoulders A, B
  and hips C, D are ``keypoints[[5, 6, 11, 12]]``); ``joints`` holds the joint centres themselves. NaN
  where a keypoint is not meaningful (phantoms);
* ``coarse`` — the whole body at 3 mm; ``windows`` — fine (0.5 mm) slabs under the scan windows and
  medium (1 mm) volumes covering their deep field of view, built lazily on first access and cached:

  ========== ============================== ==================================================
  window     volumes (finest first)         region
  ========== ============================== ==================================================
  cardiac    ``cardiac``, ``cardiac_deep``  Tang's ROI (G1–G4 from the shoulders) ± 3 cm, 4.5 cm
                                            under the skin at 0.5 mm; the ROI ± 15.5 cm (16 cm ×
                                            sin(45° + 30°): 90° sector tilted 30°), 16 cm deep, 1 mm
  liver      ``liver``, ``liver_deep``      over the liver, 4.5 cm deep at 0.5 mm; the whole
                                            liver ± 3 cm down to the couch at 1 mm
  kidney     ``kidney``, ``kidney_deep``    over both kidneys, 4.5 cm deep at 0.5 mm; both
                                            kidneys ± 4 cm down to the couch at 1 mm
  thyroid    ``thyroid``                    the anterior neck, 4.5 cm deep, 0.5 mm
  forearm    ``forearm``                    the whole left forearm (ARUS's in-vivo side), 0.5 mm
  femoral    ``femoral``                    the right femoral triangle, 4.5 cm deep, 0.5 mm
  ========== ============================== ==================================================

  Memory of the cardiac set (fine + deep + coarse) is ≈ 70 MB for an average subject.

Look-up rule: :meth:`Subject.volumes_for` lists the volumes of a scan window finest first and the coarse
volume last; a consumer takes the first that contains a point. :meth:`Subject.label_at` applies the same
rule over all volumes; 0 (air) outside all of them.
"""

from __future__ import annotations

import collections
import threading
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.cache import cache_dir, cache_key, load_arrays, load_volume, save_arrays, save_volume
from rus_gym.anatomy.model import build_body
from rus_gym.anatomy.params import SubjectParams, draw_params
from rus_gym.anatomy.raster import rasterise
from rus_gym.anatomy.shapes import Scene
from rus_gym.anatomy.volume import HeightMap, LabelVolume
from rus_gym.errors import CorruptFileError, UnknownNameError, check_choice

__all__ = [
    "COARSE_SPACING",
    "DEEP_SPACING",
    "FINE_SPACING",
    "HEIGHTMAP_SPACING",
    "PHASED_PROBE",
    "Subject",
    "VolumeSpec",
    "assemble",
    "build_subject",
    "clear_memory_cache",
    "human_windows",
    "make_subject",
    "mesh_from_heightmap",
    "slab_spec",
    "tang_cardiac_roi",
]

FloatArray = NDArray[np.float64]

COARSE_SPACING: Final = 0.003
FINE_SPACING: Final = 0.0005
DEEP_SPACING: Final = 0.001
HEIGHTMAP_SPACING: Final = 0.002
MESH_STRIDE: Final = 2
PHASED_PROBE: Final = {"sector": np.deg2rad(90.0), "depth": 0.16, "tilt": np.deg2rad(30.0)}
"""The phased-array probe the cardiac window is sized for: 90° sector, 16 cm deep, tilts up to ±30°."""
FINE_DEPTH: Final = 0.045
"""Depth under the skin covered by the 0.5 mm slabs (the near field where speckle and ribs matter)."""


class VolumeSpec:
    """Where and how finely to rasterise one volume: lower/upper corners (m) and isotropic spacing (m)."""

    def __init__(self, name: str, lo: ArrayLike, hi: ArrayLike, spacing: float):
        self.name = name
        self.spacing = float(spacing)
        lo_a = np.asarray(lo, dtype=np.float64)
        hi_a = np.asarray(hi, dtype=np.float64)
        lo_a[2] = max(lo_a[2], 0.5 * self.spacing)  # nothing below the couch top
        # snap to the spacing grid so that volumes of different subjects align
        self.origin = np.floor(lo_a / self.spacing) * self.spacing + 0.5 * self.spacing
        self.shape = tuple(int(s) for s in np.maximum(np.ceil((hi_a - self.origin) / self.spacing) + 1, 2))

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape))

    def __repr__(self) -> str:
        return (
            f"VolumeSpec({self.name!r}, origin={self.origin.round(4).tolist()}, shape={self.shape}, "
            f"spacing={self.spacing})"
        )


def rasterise_scene(scene: Scene, spec: VolumeSpec) -> LabelVolume:
    """Paint a finalised scene into the grid of ``spec``."""
    labels = np.zeros(spec.shape, dtype=np.uint8)
    prims = scene.prims
    o = spec.origin
    hi = o + (np.array(spec.shape) - 1) * spec.spacing
    keep = np.all(prims[:, 24:27] <= hi + spec.spacing, axis=1) & np.all(
        prims[:, 27:30] >= o - spec.spacing, axis=1
    )
    rasterise(
        labels,
        o,
        np.full(3, spec.spacing),
        np.ascontiguousarray(prims[keep]),
        scene.ranks(),
        np.ascontiguousarray(scene.profile),
        True,
    )
    return LabelVolume(labels=labels, spacing=np.full(3, spec.spacing), origin=o.copy(), name=spec.name)


def mesh_from_heightmap(hm: HeightMap, stride: int = MESH_STRIDE) -> tuple[FloatArray, NDArray[np.int32]]:
    """Triangulate the height map (every ``stride``-th node) over cells whose four corners are on the body."""
    z = hm.z[::stride, ::stride]
    ny, nx = z.shape
    xs = hm.x0 + np.arange(nx) * hm.dx * stride
    ys = hm.y0 + np.arange(ny) * hm.dy * stride
    on = z > 0.0
    cell = on[:-1, :-1] & on[1:, :-1] & on[:-1, 1:] & on[1:, 1:]
    used = np.zeros_like(on)
    used[:-1, :-1] |= cell
    used[1:, :-1] |= cell
    used[:-1, 1:] |= cell
    used[1:, 1:] |= cell
    index = -np.ones(on.shape, dtype=np.int64)
    index[used] = np.arange(int(used.sum()))
    jj, ii = np.nonzero(used)
    verts = np.column_stack([xs[ii], ys[jj], z[jj, ii]])
    cj, ci = np.nonzero(cell)
    v00 = index[cj, ci]
    v10 = index[cj, ci + 1]
    v01 = index[cj + 1, ci]
    v11 = index[cj + 1, ci + 1]
    # counter-clockwise seen from above, so normals point up (out of the body)
    faces = np.concatenate([np.column_stack([v00, v10, v11]), np.column_stack([v00, v11, v01])])
    return verts.astype(np.float64), faces.astype(np.int32)


CARDIAC_ROI_RATIOS: Final[tuple[tuple[float, float, float, float], ...]] = (
    (0.4, 0.25, 0.3, 0.0),
    (0.20, 0.28, 0.12, 0.09),
)
"""The ROI ratios the cardiac window volumes must cover: those of :data:`rus_gym.pipeline.roi.ROI_PRESETS`
(``tang2024``, ``parasternal``; a test keeps the two equal — anatomy does not import the pipeline)."""


def tang_cardiac_roi(
    keypoints: ArrayLike, theta: float = 0.0, ratios: tuple[float, ...] = (0.4, 0.25, 0.3, 0.0)
) -> FloatArray:
    """Tang et al. 2024 §2.2.3: ROI corners G1, G2, G3, G4 (4×2, body-frame x, y) from the shoulders.

    A'', B'' are the shoulders (keypoints 5, 6) projected on the couch plane, l = |A''B''|, E their
    midpoint. G1 lies on the perpendicular bisector towards the feet with |G1E| = r₁ l (paper: 0.4), G1G3 runs
    along the body axis with length r₂ l (0.25), and G2, G4 are r₃ l (0.3) towards the subject's left (the
    cardiac side), G1G2 turned by ``theta`` from A''B''; ``ratios`` = (r₁, r₂, r₃[, r₄]) with r₄ l an offset of
    G1 off the bisector towards the subject's left (0 in the paper).
    """
    r1, r2, r3 = ratios[:3]
    r4 = ratios[3] if len(ratios) > 3 else 0.0
    kp = np.asarray(keypoints, dtype=np.float64)
    A, B = kp[5, :2], kp[6, :2]
    l = float(np.linalg.norm(A - B))
    if not np.isfinite(l) or l < 1e-6:
        raise ValueError(f"keypoints: shoulders must be distinct finite points, got A={A}, B={B}")
    u = (A - B) / l  # towards the subject's left
    down = np.array([u[1], -u[0]])  # towards the feet
    E = 0.5 * (A + B)
    c, s = np.cos(theta), np.sin(theta)
    side = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
    G1 = E + r1 * l * down + r4 * l * u
    G3 = G1 + r2 * l * down
    w = r3 * l / max(abs(float(side @ u)), 1e-6)
    G2 = G1 + w * side
    G4 = G3 + w * side
    return np.array([G1, G2, G3, G4])


class _LazyVolumes(Mapping[str, LabelVolume]):
    """name → LabelVolume, each built (or read from the disk cache) on first access."""

    def __init__(self, builders: dict[str, Callable[[], LabelVolume]]):
        self._builders = builders
        self._built: dict[str, LabelVolume] = {}
        self._lock = threading.Lock()

    def __getitem__(self, name: str) -> LabelVolume:
        if name not in self._builders:
            raise UnknownNameError("window", name, self._builders)
        with self._lock:
            if name not in self._built:
                self._built[name] = self._builders[name]()
            return self._built[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._builders)

    def __len__(self) -> int:
        return len(self._builders)

    def is_built(self, name: str) -> bool:
        return name in self._built

    def __getstate__(self) -> dict[str, object]:  # the lock cannot be copied or pickled
        return {"_builders": self._builders, "_built": dict(self._built)}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


class Subject:
    """A virtual subject or phantom (see the module docstring for the attributes).

    ``id`` is the subject id (negative for phantoms and imported label maps), ``params`` the drawn
    :class:`SubjectParams` (``None`` for phantoms and imports), ``landmarks`` named body-frame points
    (organ centres, …), ``regions`` body-frame boxes ``(2, 3)`` of the painted structures by name.
    """

    def __init__(
        self,
        *,
        id: int,
        name: str,
        params: SubjectParams | None,
        heightmap: HeightMap,
        keypoints: FloatArray,
        joints: FloatArray,
        coarse: LabelVolume,
        windows: Mapping[str, LabelVolume],
        groups: dict[str, tuple[str, ...]],
        landmarks: dict[str, FloatArray] | None = None,
        regions: dict[str, FloatArray] | None = None,
    ):
        self.id = int(id)
        self.name = name
        self.params = params
        self.heightmap = heightmap
        self.surface_vertices, self.surface_faces = mesh_from_heightmap(heightmap)
        self.keypoints = np.asarray(keypoints, dtype=np.float64)
        self.joints = np.asarray(joints, dtype=np.float64)
        self.coarse = coarse
        self.windows = windows
        self.groups = dict(groups)
        self.landmarks = dict(landmarks or {})
        self.regions = dict(regions or {})

    def __repr__(self) -> str:
        return f"Subject(id={self.id}, name={self.name!r}, windows={list(self.groups)})"

    @property
    def window_names(self) -> tuple[str, ...]:
        """The scan windows :meth:`volumes_for` accepts."""
        return (*self.groups, "body")

    def volumes_for(self, window: str) -> list[LabelVolume]:
        """Volumes of a scan window, finest first, the whole-body coarse volume last."""
        check_choice("window", window, self.window_names)
        if window == "body":
            return [self.coarse]
        vols = [self.windows[n] for n in self.groups[window]]
        vols.sort(key=lambda v: float(v.spacing.min()))
        return [*vols, self.coarse]

    def all_volumes(self) -> list[LabelVolume]:
        """Every volume (builds all windows), finest first, coarse last."""
        vols = sorted((self.windows[n] for n in self.windows), key=lambda v: float(v.spacing.min()))
        return [*vols, self.coarse]

    def label_at(self, points: ArrayLike, window: str | None = None) -> NDArray[np.uint8]:
        """Labels at body-frame points (…, 3): first volume containing the point, finest first; 0 outside.

        With ``window`` only that window's volumes (and the coarse one) are consulted, so other windows
        are not built.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have a last dimension of 3, got shape {p.shape}")
        flat = p.reshape(-1, 3)
        out = np.zeros(len(flat), dtype=np.uint8)
        todo = np.ones(len(flat), dtype=bool)
        vols = self.all_volumes() if window is None else self.volumes_for(window)
        for v in vols:
            if not todo.any():
                break
            idx = np.nonzero(todo)[0]
            inside = v.contains(flat[idx])
            hit = idx[inside]
            out[hit] = v.sample(flat[hit])
            todo[hit] = False
        return out.reshape(p.shape[:-1])


# ------------------------------------------------------------------------------------------------------
# building virtual subjects


def slab_spec(
    name: str,
    hm: HeightMap,
    lo_xy: ArrayLike,
    hi_xy: ArrayLike,
    depth: float,
    spacing: float,
    body_lo: FloatArray,
    body_hi: FloatArray,
    max_span: float = np.inf,
    z_top: float | None = None,
    cover_z: float | None = None,
) -> VolumeSpec:
    """A volume over the box lo_xy–hi_xy from ``depth`` under the lowest skin point (but at most
    ``max_span`` below the highest one minus ``depth``, and at least down to ``cover_z`` − 5 mm) up to
    3 mm over the highest skin point (or ``z_top``)."""
    lo = np.maximum(np.asarray(lo_xy, dtype=np.float64), body_lo[:2])
    hi = np.minimum(np.asarray(hi_xy, dtype=np.float64), body_hi[:2])
    X = hm.x0 + np.arange(hm.shape[1]) * hm.dx
    Yg = hm.y0 + np.arange(hm.shape[0]) * hm.dy
    z = hm.z[np.ix_((Yg >= lo[1]) & (Yg <= hi[1]), (lo[0] <= X) & (hi[0] >= X))]
    z = z[z > 0]
    zmin, zmax = (float(z.min()), float(z.max())) if z.size else (0.0, float(body_hi[2]))
    if z_top is not None:
        zmax = min(zmax, z_top)
    zlo = max(0.0, zmin - depth, zmax - depth - max_span)
    if cover_z is not None:  # reach down to the target's deepest point
        zlo = max(0.0, min(zlo, cover_z - 0.005))
    return VolumeSpec(name, (*lo, zlo), (*hi, zmax + 0.003), spacing)


def human_windows(
    scene: Scene,
    hm: HeightMap,
    keypoints: FloatArray,
    body_lo: FloatArray,
    body_hi: FloatArray,
    which: tuple[str, ...] = ("cardiac", "liver", "kidney", "thyroid", "forearm", "femoral"),
) -> tuple[dict[str, VolumeSpec], dict[str, tuple[str, ...]]]:
    """Scan-window volumes of a human body: cardiac (Tang's ROI), liver and kidneys (MORUSS), thyroid,
    left forearm (ARUS), right femoral vein (MORUSS)."""
    specs: dict[str, VolumeSpec] = {}
    groups: dict[str, tuple[str, ...]] = {}
    reg = scene.regions()

    def add(
        name: str,
        lo: ArrayLike,
        hi: ArrayLike,
        depth: float,
        spacing: float,
        span: float = np.inf,
        z_top: float | None = None,
        cover_z: float | None = None,
    ) -> None:
        specs[name] = slab_spec(name, hm, lo, hi, depth, spacing, body_lo, body_hi, span, z_top, cover_z)

    if "cardiac" in which:
        # Tang's ROI (both presets) on the left chest; fine near field, then the deep field of the tilted sector
        roi = np.concatenate([tang_cardiac_roi(keypoints, ratios=r) for r in CARDIAC_ROI_RATIOS])
        r_lo, r_hi = roi.min(axis=0), roi.max(axis=0)
        add("cardiac", r_lo - 0.03, r_hi + 0.03, FINE_DEPTH, FINE_SPACING)
        reach = PHASED_PROBE["depth"] * np.sin(0.5 * PHASED_PROBE["sector"] + PHASED_PROBE["tilt"])
        trunk_half = float(scene.profile[1].max()) + 0.01
        add(
            "cardiac_deep",
            np.maximum(r_lo - reach, (-trunk_half, -np.inf)),
            np.minimum(r_hi + reach, (trunk_half, np.inf)),
            PHASED_PROBE["depth"],
            DEEP_SPACING,
        )
        groups["cardiac"] = ("cardiac", "cardiac_deep")
    if "liver" in which and "liver" in reg:
        lv = np.stack(
            [
                np.minimum(reg["liver"][0], reg.get("liver_left_lobe", reg["liver"])[0]),
                np.maximum(reg["liver"][1], reg.get("liver_left_lobe", reg["liver"])[1]),
            ]
        )
        add("liver", lv[0, :2] - 0.02, lv[1, :2] + 0.02, FINE_DEPTH, FINE_SPACING, span=0.02)
        add("liver_deep", lv[0, :2] - 0.03, lv[1, :2] + 0.03, 0.5, DEEP_SPACING)
        groups["liver"] = ("liver", "liver_deep")
    if "kidney" in which and "kidney_left" in reg:
        kl, kr = reg["kidney_left"], reg["kidney_right"]
        k_lo, k_hi = np.minimum(kl[0], kr[0]), np.maximum(kl[1], kr[1])
        add("kidney", k_lo[:2] - 0.03, k_hi[:2] + 0.03, FINE_DEPTH, FINE_SPACING, span=0.02)
        add("kidney_deep", k_lo[:2] - 0.04, k_hi[:2] + 0.04, 0.5, DEEP_SPACING)
        groups["kidney"] = ("kidney", "kidney_deep")
    if "thyroid" in which and "thyroid" in reg:
        th = np.stack(
            [
                np.minimum(reg["thyroid"][0], reg.get("thyroid_isthmus", reg["thyroid"])[0]),
                np.maximum(reg["thyroid"][1], reg.get("thyroid_isthmus", reg["thyroid"])[1]),
            ]
        )
        add(
            "thyroid",
            th[0, :2] - (0.035, 0.005),
            th[1, :2] + (0.035, 0.02),
            FINE_DEPTH,
            FINE_SPACING,
            span=0.01,
            cover_z=float(th[0, 2]) - 0.01,
        )
        groups["thyroid"] = ("thyroid",)
    if "forearm" in which and "forearm" in reg:
        fl = _left_part(scene, "forearm")
        add("forearm", fl[0, :2] - 0.01, fl[1, :2] + 0.01, 0.2, FINE_SPACING, z_top=float(fl[1, 2]) + 0.002)
        groups["forearm"] = ("forearm",)
    if "femoral" in which and "femoral_vein_right" in reg:
        fv = reg["femoral_vein_right"]
        # the femoral triangle: the upper 15 cm of the vein below the inguinal ligament
        add(
            "femoral",
            (fv[0, 0] - 0.035, fv[1, 1] - 0.15),
            (fv[1, 0] + 0.035, fv[1, 1] + 0.02),
            FINE_DEPTH,
            FINE_SPACING,
            span=0.02,
            cover_z=float(fv[1, 2]) - 0.02,
        )
        groups["femoral"] = ("femoral",)
    return specs, groups


def _left_part(scene: Scene, name: str) -> FloatArray:
    """Box of the shapes called ``name`` on the subject's left (x > 0)."""
    P = scene.prims
    sel = np.array([n == name for n in scene.names]) & (P[:, 3] > 0)
    return np.stack([P[sel, 24:27].min(axis=0), P[sel, 27:30].max(axis=0)])


def heightmap_of(
    scene: Scene, lo: FloatArray, hi: FloatArray, spacing: float = HEIGHTMAP_SPACING
) -> HeightMap:
    """Skin height above the couch over the box lo–hi (x, y) on a ``spacing`` grid."""
    from rus_gym.anatomy.raster import column_tops

    x0 = float(np.floor(lo[0] / spacing) * spacing)
    y0 = float(np.floor(lo[1] / spacing) * spacing)
    nx = int(np.ceil((hi[0] - x0) / spacing)) + 1
    ny = int(np.ceil((hi[1] - y0) / spacing)) + 1
    xs = np.asarray(x0 + np.arange(nx) * spacing, dtype=np.float64)
    ys = np.asarray(y0 + np.arange(ny) * spacing, dtype=np.float64)
    z = column_tops(xs, ys, np.ascontiguousarray(scene.prims), np.ascontiguousarray(scene.profile))
    return HeightMap(z=z, x0=x0, y0=y0, dx=spacing, dy=spacing)


def surface_keypoints(hm: HeightMap, joints: FloatArray) -> FloatArray:
    """Skin points vertically above the joints (the joint itself where the map is empty)."""
    z = hm.height_at(joints[:, 0], joints[:, 1])
    kp = joints.copy()
    kp[:, 2] = np.where(z > 0, np.maximum(z, joints[:, 2]), joints[:, 2])
    return kp


_MEMORY: collections.OrderedDict[tuple[str, str], Subject] = collections.OrderedDict()
_MEMORY_SIZE: Final = 2
_MEMORY_LOCK = threading.Lock()


def clear_memory_cache() -> None:
    """Forget the subjects kept in memory (the disk cache is untouched)."""
    with _MEMORY_LOCK:
        _MEMORY.clear()


def _cached_volume(path: Path | None, build: Callable[[], LabelVolume]) -> LabelVolume:
    if path is not None and path.exists():
        try:
            return load_volume(path)
        except CorruptFileError as exc:
            warnings.warn(f"{exc}; rebuilding it", RuntimeWarning, stacklevel=3)
    vol = build()
    if path is not None:
        save_volume(path, vol)
    return vol


WindowFn = Callable[
    [HeightMap, FloatArray, FloatArray, FloatArray], tuple[dict[str, VolumeSpec], dict[str, tuple[str, ...]]]
]


def assemble(
    *,
    kind: str,
    payload: Mapping[str, object],
    scene: Scene,
    joints: FloatArray,
    window_fn: WindowFn,
    subject_id: int,
    name: str,
    params: SubjectParams | None,
    cache: str | Path | bool | None,
    landmarks: dict[str, FloatArray] | None = None,
    coarse_spacing: float = COARSE_SPACING,
) -> Subject:
    """Turn a finalised scene into a :class:`Subject`: height map, keypoints, coarse volume, lazy windows.

    ``kind`` and ``payload`` form the disk-cache key; ``window_fn(heightmap, keypoints, lo, hi)`` returns
    the window volume specs and their groups. Joints that are NaN give NaN keypoints.
    """
    key = cache_key(kind, payload)
    root = (
        None
        if cache is False
        else cache_dir(None if cache is None or cache is True else cache) / "anatomy" / key
    )
    lo, hi = scene.bounds()
    lo = lo - 0.006
    hi = hi + 0.006
    lo[2] = 0.0
    core_path = None if root is None else root / "core.npz"
    core = None
    if core_path is not None and core_path.exists():
        try:
            core = load_arrays(core_path)
        except CorruptFileError as exc:
            warnings.warn(f"{exc}; rebuilding it", RuntimeWarning, stacklevel=2)
    if core is None:
        hm = heightmap_of(scene, lo, hi)
        core = {"hm_z": hm.z, "hm_grid": np.array([hm.x0, hm.y0, hm.dx, hm.dy])}
        if core_path is not None:
            save_arrays(core_path, core)
    g = core["hm_grid"]
    hm = HeightMap(z=core["hm_z"], x0=float(g[0]), y0=float(g[1]), dx=float(g[2]), dy=float(g[3]))
    ok = np.all(np.isfinite(joints), axis=1)
    keypoints = np.full_like(joints, np.nan)
    if ok.any():
        keypoints[ok] = surface_keypoints(hm, joints[ok])
    coarse_spec = VolumeSpec("coarse", lo, hi, coarse_spacing)
    coarse = _cached_volume(
        None if root is None else root / "coarse.npz", lambda: rasterise_scene(scene, coarse_spec)
    )
    specs, groups = window_fn(hm, keypoints, lo, hi)

    def builder(spec: VolumeSpec) -> Callable[[], LabelVolume]:
        return lambda: _cached_volume(
            None if root is None else root / f"{spec.name}.npz", lambda: rasterise_scene(scene, spec)
        )

    windows = _LazyVolumes({n: builder(sp) for n, sp in specs.items()})
    return Subject(
        id=subject_id,
        name=name,
        params=params,
        heightmap=hm,
        keypoints=keypoints,
        joints=joints,
        coarse=coarse,
        windows=windows,
        groups=groups,
        landmarks=landmarks,
        regions=scene.regions(),
    )


def build_subject(
    params: SubjectParams,
    subject_id: int = -1,
    *,
    cache: str | Path | bool | None = None,
    name: str | None = None,
) -> Subject:
    """Build (or read from the disk cache) the virtual human of ``params``.

    ``cache``: a directory, ``None`` for the default (``$RUS_GYM_CACHE`` or ``~/.cache/rus_gym``) or
    ``False`` for no disk cache.
    """
    body = build_body(params)

    def window_fn(
        hm: HeightMap, kp: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[dict[str, VolumeSpec], dict[str, tuple[str, ...]]]:
        return human_windows(body.scene, hm, kp, lo, hi)

    return assemble(
        kind="human",
        payload=params.as_dict(),
        scene=body.scene,
        joints=body.joints,
        window_fn=window_fn,
        subject_id=subject_id,
        name=name or (f"subject-{subject_id:04d}" if subject_id >= 0 else "custom"),
        params=params,
        cache=cache,
        landmarks=body.landmarks,
    )


def make_subject(subject_id: int, *, cache: str | Path | bool | None = None) -> Subject:
    """The virtual subject ``subject_id`` (0 ≤ id < 1300): deterministic, kept in memory and on disk.

    See :data:`rus_gym.anatomy.params.SPLITS` for the train/val/test/ood ids. The bench phantoms' ids
    (:data:`rus_gym.anatomy.phantoms.PHANTOM_IDS`, −1 … −7) give :func:`~rus_gym.anatomy.phantoms.phantom`.
    Ids registered by :func:`rus_gym.anatomy.imported.register` (imported CTs and label maps) load their
    directory.
    """
    from rus_gym.anatomy import imported
    from rus_gym.anatomy.phantoms import PHANTOM_IDS, phantom

    if imported.is_imported(subject_id):
        return imported.load_imported(imported.imported_path(subject_id), int(subject_id))
    for name, pid in PHANTOM_IDS.items():
        if int(subject_id) == pid:
            return phantom(name, cache=cache)
    params = draw_params(subject_id)
    mkey = (str(cache), cache_key("human", params.as_dict()))
    with _MEMORY_LOCK:
        if mkey in _MEMORY:
            _MEMORY.move_to_end(mkey)
            return _MEMORY[mkey]
    s = build_subject(params, int(subject_id), cache=cache)
    with _MEMORY_LOCK:
        _MEMORY[mkey] = s
        while len(_MEMORY) > _MEMORY_SIZE:
            _MEMORY.popitem(last=False)
    return s
