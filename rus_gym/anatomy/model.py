"""The parametric human body: :class:`SubjectParams` → a :class:`~rus_gym.anatomy.shapes.Scene` of organs.

Frames and conventions: the anatomy is laid out in an *anatomical* frame equal to the body frame of
``rus_gym.anatomy.volume`` (origin on the couch top, on the midline, at the level of the sternal notch;
x to the subject's left, y to the head, z up) for an unrotated subject; the posture rotation
``Rz(yaw) @ Ry(roll)`` then turns it about the origin. Longitudinal stations are fractions of stature
from the soles (Drillis & Contini 1966 segment proportions: sternal notch 0.818 H, nipples 0.72 H, waist
0.62 H, hip joint 0.52 H, crotch 0.47 H, knee 0.285 H, ankle 0.04 H, head centre 0.935 H).

What is modelled, outer to inner (painting order matters, see :mod:`rus_gym.anatomy.raster`):

* skin, subcutaneous fat and muscle layers of the trunk (generalised cylinder with a half-elliptic
  anterior and a flatter posterior section), neck, head, deltoids, arms, forearms, hands, thighs, calves
  and feet; layer thicknesses are parameters (fat from BMI), the anterior fat thinner over the sternum;
* breasts (a skin/fat mound with glandular tissue for female subjects, fallen laterally and flattened
  as when supine; a small gland disc for male);
* lungs (air-filled, superellipsoids inside the rib cage), liver (right lobe on the subject's right =
  −x, left lobe across the midline), heart (pericardium, myocardium, four blood chambers and the
  right ventricle's inferior margin; long axis tilted by ``heart_azimuth`` / ``heart_elevation``),
  aorta (ascending, arch, descending along the spine), inferior vena cava, kidneys (posterior, right one
  lower, with renal-sinus fat), thyroid lobes and isthmus beside the trachea (air), carotid arteries and
  jugular veins;
* bones: ribs as curved tubes following the chest wall with intercostal gaps and costal cartilage
  (true ribs 1–7 to the sternum, false ribs to the costal margin, two floating ribs), sternum, clavicles,
  scapulae, spine (vertebral bodies with cartilage discs, spinous processes, spinal cord), pelvis (iliac
  wings, sacrum, pubis), femurs, humeri, ulna and radius;
* the forearm of ARUS (003_5c615332ef8e7054.txt, Table II): pronated (dorsal side up), ulna on the
  medial side and radius on the lateral side (a parallel, mid-prone simplification), and the four
  extensors between the subcutaneous fat and the bones, from the ulnar to the radial side: extensor
  carpi ulnaris, extensor digiti minimi, extensor digitorum, extensor carpi radialis brevis;
* femoral veins (and arteries, as blood) in the thighs (MORUSS's femoral-vein target).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.params import SubjectParams
from rus_gym.anatomy.shapes import Scene, frame_from_axis, masks
from rus_gym.geometry import rotx, roty, rotz

__all__ = ["COCO_KEYPOINTS", "BodyModel", "build_body", "posture_rotation"]

FloatArray = NDArray[np.float64]

COCO_KEYPOINTS = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)
"""COCO-17 keypoint names in index order (left = subject's left = +x)."""

SKIN = masks(0)
FAT = masks(0, 1)
MUSCLE = masks(0, 1, 2)
FILL = masks(0, 1, 2, 3)
ORGAN = masks(4, 5)
VESSEL = masks(3, 4, 5)
BONE = masks(3, 4, 5)
IN_FAT = masks(2)
IN_MUSCLE = masks(3)
FOREARM_BONE = masks(3, 5)
IN_ORGAN = masks(5)
#: width w (m) of the presternal thinning of the anterior subcutaneous fat, ``exp(−(x/w)²)``
MEDIAL_FAT_WIDTH = 0.05
#: lateral shift of the supine breast mound per metre of breast projection
BREAST_SUPINE_SHIFT = 0.6


@dataclass
class BodyModel:
    """A built scene plus the landmarks derived with it (all in the body frame after posture)."""

    scene: Scene
    joints: FloatArray  # (17, 3) COCO joint centres
    regions: dict[str, FloatArray] = field(default_factory=dict)  # name → (2, 3) lo/hi boxes of organs
    landmarks: dict[str, FloatArray] = field(default_factory=dict)  # named points (body frame)
    # rib centre lines, "rib_<k>_<left|right>" → (17, 3) points from the spine to the anterior end
    ribs: dict[str, FloatArray] = field(default_factory=dict)


def posture_rotation(p: SubjectParams) -> FloatArray:
    """R_body_anatomical = Rz(yaw) @ Ry(roll) (roll about the couch-level long axis, then yaw)."""
    return rotz(p.yaw) @ roty(p.roll)


def _layers(sc: Scene, kind: str, *args: object, thick: tuple[float, ...], tissues: tuple[str, ...], name: str) -> None:
    """Nested layers of one shape: skin (surface), then each next tissue shrunk by the next thickness."""
    mk = (SKIN, FAT, MUSCLE, FILL)
    inset = 0.0
    for n, tissue in enumerate(tissues):
        if n > 0:
            inset += thick[n - 1]
        if kind == "capsule":
            p0, p1, r = args
            assert isinstance(r, float)
            if r - inset <= 0:
                break
            sc.capsule(tissue, mk[n], p0, p1, r - inset, surface=(n == 0), name=name)  # type: ignore[arg-type]
        elif kind == "ellipsoid":
            c, semi, R = args
            s = np.asarray(semi, dtype=np.float64) - inset
            if s.min() <= 0:
                break
            sc.ellipsoid(tissue, mk[n], c, tuple(s), R, surface=(n == 0), name=name)  # type: ignore[arg-type]
        else:
            c, semi, expo, R = args
            s = np.asarray(semi, dtype=np.float64) - inset
            if s.min() <= 0:
                break
            sc.superellipsoid(tissue, mk[n], c, tuple(s), expo, R, surface=(n == 0), name=name)  # type: ignore[arg-type]


def _rib_cart_x(k: int, n: int) -> float:
    """Half-width of the costal cartilage of true rib k (−1: false rib, −2: floating rib)."""
    if k <= 7:
        return 0.028 + 0.009 * k
    return -1.0 if k <= n - 2 else -2.0


def _rib_paths(
    p: SubjectParams,
    sc: Scene,
    fat: Callable[[float], float],
    fat_x: Callable[[float, float], float],
    st_in: Callable[[float], float],
    y_t1: float,
    r_rib: float,
) -> dict[tuple[int, int], FloatArray]:
    """Centre lines (17, 3) of the ribs, (k, side) → points from the spine to the anterior end.

    Rib k leaves the spine at ``y_t1 − (k − 1) rib_spacing`` and descends anteriorly; true ribs 1–7
    end in costal cartilage that rises to the sternum's depth, false ribs reach the costal margin and
    the two floating ribs end in the flank.
    """
    sh = p.height / 1.75
    ts, tm = p.skin_thickness, p.muscle_thickness
    n = p.n_ribs
    n_true, n_float = 7, 2
    out: dict[tuple[int, int], FloatArray] = {}
    for k in range(1, n + 1):
        y_post = y_t1 - (k - 1) * p.rib_spacing
        drop = (0.035 + 0.055 * min(k - 1, 6) / 6 + 0.006 * max(0, k - 7)) * sh
        cart_x = _rib_cart_x(k, n)
        for side in (1, -1):
            a0 = sc.trunk_section(y_post, ts + fat(y_post) + tm + r_rib)[0]
            phi0 = float(np.arcsin(min(0.9, 0.036 / a0)))
            if k <= n_true:
                y_end = y_post - drop
                a_end = sc.trunk_section(y_end, ts + fat(y_end) + tm + r_rib)[0]
                phi_end = np.pi - float(np.arcsin(min(0.9, 0.018 / a_end)))
            elif k <= n - n_float:
                phi_end = (0.90 - 0.045 * (k - n_true - 1)) * np.pi
            else:
                phi_end = (0.62 - 0.1 * (k - (n - n_float) - 1)) * np.pi
            ptsr = []
            for phi in np.linspace(phi0, phi_end, 17):
                s = (phi - phi0) / (np.pi - phi0)
                y = y_post - drop * s**1.3
                base_in = ts + fat(y) + tm + r_rib + 0.035 * max(0.0, np.cos(phi)) ** 2
                aa, btt, zc = sc.trunk_section(y, 0.0)
                x_guess = (aa - base_in) * np.sin(phi)
                if np.cos(phi) < 0:  # anterior: the fat thins towards the sternum
                    base_in += fat_x(x_guess, y) - fat(y)
                inset = base_in
                if k <= n_true and abs(x_guess) < cart_x:
                    # the cartilage rises to the sternum's depth over its length
                    f = float(np.clip((cart_x - abs(x_guess)) / (cart_x - 0.018), 0.0, 1.0))
                    inset = base_in + (st_in(y) - base_in) * (f * f * (3 - 2 * f))
                aa, btt, zc = sc.trunk_section(y, inset)
                b = (zc - inset) if np.cos(phi) > 0 else btt
                ptsr.append(np.array([side * aa * np.sin(phi), y, zc - b * np.cos(phi)]))
            out[(k, side)] = np.array(ptsr)
    return out


def rib_cross(path: ArrayLike, x_abs: float) -> FloatArray:
    """Point of a rib's centre line (n, 3) where its anterior part (past its most lateral point)
    crosses |x| = ``x_abs``; the nearest end when it does not reach that far."""
    P = np.asarray(path, dtype=np.float64)
    i_lat = int(np.argmax(np.abs(P[:, 0])))
    A = P[i_lat:]
    ax = np.abs(A[:, 0])  # decreasing from the lateral-most point to the anterior end
    if len(A) < 2 or x_abs >= ax[0]:
        return A[0].copy()
    if x_abs <= ax[-1]:
        # extend along the last segment (the cartilage runs on to the sternum)
        d = A[-1] - A[-2]
        t = (ax[-1] - x_abs) / max(abs(d[0]), 1e-9)
        return A[-1] + t * d * np.sign(ax[-2] - ax[-1])
    return np.array([np.interp(x_abs, ax[::-1], A[::-1, c]) for c in range(3)])


def _chest_frame(sc: Scene, z_ant: Callable[..., float], x: float, y: float) -> tuple[FloatArray, FloatArray]:
    """Rotation whose local z is the outward normal of the anterior trunk surface at (x, y) and whose
    local y runs up the chest, plus the surface point."""
    e = 0.002
    z0 = z_ant(x, y)
    dzdx = (z_ant(x + e, y) - z_ant(x - e, y)) / (2 * e)
    dzdy = (z_ant(x, y + e) - z_ant(x, y - e)) / (2 * e)
    n = np.array([-dzdx, -dzdy, 1.0])
    return frame_from_axis((0.0, 1.0, dzdy), up=n), np.array([x, y, z0])


def _ellipsoid_top(R: FloatArray, semi: ArrayLike, dx: float, dy: float) -> float | None:
    """Highest z of the ellipsoid (centre 0, rotation R, semi-axes) over the column (dx, dy), or None."""
    s = np.asarray(semi, dtype=np.float64)
    u = (R.T @ np.array([0.0, 0.0, 1.0])) / s
    v = (R.T @ np.array([dx, dy, 0.0])) / s
    a, b, c = u @ u, 2 * u @ v, v @ v - 1.0
    disc = b * b - 4 * a * c
    if disc < 0:
        return None
    return float((-b + np.sqrt(disc)) / (2 * a))


def build_body(p: SubjectParams) -> BodyModel:
    """Lay out the whole body of ``p`` as painted shapes (see the module docstring)."""
    sc = Scene()
    H = p.height
    sh = H / 1.75
    db = p.bmi - 24.0
    ts, tf, tm = p.skin_thickness, p.fat_thickness, p.muscle_thickness
    tw, td, sw, hw = p.thorax_width, p.thorax_depth, p.shoulder_width, p.hip_width

    def Y(frac: float) -> float:
        return (frac - 0.818) * H

    abd = float(np.clip(td * (0.90 + 0.022 * db), 0.14, 0.38))
    waist_w = tw * (0.84 + 0.012 * db)
    hipd = 0.19 * (1.0 + 0.02 * db) * sh**0.5
    # ---- trunk profile (anatomical frame) -----------------------------------------------------------
    ys = [Y(0.47), Y(0.52), Y(0.58), Y(0.62), Y(0.69), Y(0.72), Y(0.785), 0.0, 0.045 * sh]
    a = [
        0.46 * hw,
        hw / 2,
        0.25 * (hw + waist_w),
        waist_w / 2,
        0.485 * tw,
        tw / 2,
        max(0.5 * tw, 0.44 * sw),
        0.45 * sw,
        0.30 * sw,
    ]
    bt = [
        0.5 * hipd,
        0.5 * hipd,
        0.5 * abd,
        0.55 * abd,
        0.54 * td,
        0.55 * td,
        0.50 * td,
        0.33 * td,  # the sternal notch: the chest's front drops to the neck
        0.12 * td,  # base of the neck: lower than the neck itself, which covers it in front
    ]
    bb = [
        0.5 * hipd,
        0.5 * hipd,
        0.45 * abd,
        0.45 * abd,
        0.45 * td,
        0.45 * td,
        0.45 * td,
        0.45 * td,
        0.40 * td,
    ]
    # subcutaneous fat: thinner over the chest, thicker over the abdomen (and hips of female subjects).
    # Over the sternum it thins further towards the midline: on coronary CT the presternal fat measures a
    # median 9 mm (3–23 mm) in men and 20 mm (10–44 mm) in women (95 adults; Current Medical Imaging 21,
    # e15734056362293, 2025, "presternal fatty tissue thickness"). The trunk's chest fat at the BMI of
    # such coronary-CT cohorts (≈ 29–30) is 20 mm (men) and 27 mm (women), so d = 0.5 (men) and 0.3
    # (women) of it is missing at the midline, fading with exp(−(x/5 cm)²): the pectoral fat at the
    # midclavicular line stays whole.
    hip_fat = 1.2 if p.sex == "female" else 1.0
    d_ps = 0.3 if p.sex == "female" else 0.5
    sc.set_profile(
        ys,
        a,
        bt,
        bb,
        fat_factor=[hip_fat, hip_fat, 1.2, 1.15, 0.8, 0.75, 0.7, 0.6, 0.6],
        medial_fat=[0.0, 0.0, 0.0, 0.0, 0.0, d_ps, d_ps, d_ps, 0.5 * d_ps],
    )
    w_ps = MEDIAL_FAT_WIDTH

    def fat(y: float) -> float:
        """Subcutaneous fat thickness of the trunk at station y (away from the sternum)."""
        return tf * sc.fat_factor(y)

    def fat_x(x: float, y: float) -> float:
        """Subcutaneous fat thickness of the anterior trunk at (x, y), thinner over the sternum."""
        return fat(y) * sc.medial_fat(x, y, w_ps)

    y_bot, y_top = ys[0], ys[-1]
    for n, (tissue, mk) in enumerate((("skin", SKIN), ("fat", FAT), ("muscle", MUSCLE), ("soft_tissue", FILL))):
        inset = (0.0, ts, ts, ts + tm)[n]
        sc.trunk(
            tissue,
            mk,
            inset,
            y_bot,
            y_top,
            fat=(0.0, 0.0, tf, tf)[n],
            surface=(n == 0),
            name="trunk",
            medial_width=w_ps if n >= 2 else 0.0,
        )

    def z_ant(x: float, y: float, inset: float = 0.0) -> float:
        """Height of the anterior trunk surface (shrunk by ``inset``) at (x, y), anatomical frame."""
        aa, btt, zc = sc.trunk_section(y, inset)
        return zc + btt * float(np.sqrt(max(0.0, 1.0 - (x / aa) ** 2)))

    joints = np.zeros((17, 3))
    regions: dict[str, FloatArray] = {}
    land: dict[str, FloatArray] = {}

    # ---- neck and head --------------------------------------------------------------------------------
    r_neck = 0.057 * (1 + 0.012 * db) * sh**0.5
    zn = max(r_neck, 0.40 * td)
    _layers(
        sc,
        "capsule",
        (0.0, -0.03, zn),
        (0.0, 0.115 * sh, zn),
        float(r_neck),
        thick=(ts, 0.6 * tf, 0.008),
        tissues=("skin", "fat", "muscle", "soft_tissue"),
        name="neck",
    )
    yh = Y(0.935)
    head_semi = np.array([0.076, 0.112 * sh, 0.096])
    zh = head_semi[2]
    _layers(
        sc,
        "ellipsoid",
        (0.0, yh, zh),
        head_semi,
        None,
        thick=(ts, 0.003, 0.002),
        tissues=("skin", "fat", "muscle", "soft_tissue"),
        name="head",
    )
    sc.ellipsoid("bone", BONE, (0.0, yh, zh), tuple(head_semi - 0.008))
    sc.ellipsoid("soft_tissue", masks(6), (0.0, yh, zh), tuple(head_semi - 0.0145), name="brain")
    sc.ellipsoid("skin", SKIN, (0.0, yh - 0.02 * sh, 2 * zh - 0.004), (0.012, 0.022, 0.02), surface=True, name="nose")
    joints[0] = (0.0, yh - 0.025 * sh, 2 * zh + 0.012)
    for side, k in ((1, 1), (-1, 2)):
        joints[k] = (side * 0.032, yh + 0.012 * sh, zh + 0.082)
    for side, k in ((1, 3), (-1, 4)):
        joints[k] = (side * 0.075, yh + 0.0, zh)

    # ---- shoulders and arms ---------------------------------------------------------------------------
    alpha = p.arm_abduction
    r_ua = 0.043 * (1 + 0.02 * db)
    w_fa = p.forearm_width
    d_fa = 0.75 * w_fa
    tf_arm = float(np.clip(0.25 * tf + 0.0015, 0.002, 0.007))  # forearm subcutaneous fat: 2–7 mm
    forearm_info: dict[int, tuple[FloatArray, FloatArray]] = {}
    for side, ks, ke, kw in ((1, 5, 7, 9), (-1, 6, 8, 10)):
        J = np.array([side * (0.5 * sw - 0.03), -0.015 * sh, 0.45 * td])
        joints[ks] = J
        _layers(
            sc,
            "ellipsoid",
            J + np.array([side * 0.005, -0.01, 0.0]),
            (0.052, 0.075, 0.056) * np.array(1 + 0.01 * db),
            None,
            thick=(ts, 0.6 * tf),
            tissues=("skin", "fat", "muscle"),
            name="deltoid",
        )
        u = np.array([side * np.sin(alpha), -np.cos(alpha), 0.0])
        z_el = 0.5 * d_fa + 0.004
        Lh = float(np.sqrt(max(p.upper_arm_length**2 - (J[2] - z_el) ** 2, 0.01)))
        E = np.array([J[0], J[1], z_el]) + Lh * u
        # keep the elbow beside the trunk: its axis at least one arm radius outside the trunk surface
        a_el = sc.trunk_section(float(E[1]))[0]
        if side * E[0] < a_el + 0.8 * r_ua:
            E[0] = side * (a_el + 0.8 * r_ua)
        joints[ke] = E
        _layers(
            sc,
            "capsule",
            J,
            E,
            float(r_ua),
            thick=(ts, 0.6 * tf),
            tissues=("skin", "fat", "muscle"),
            name="upper_arm",
        )
        sc.capsule("bone", BONE, J, J, 0.021, name="humeral_head")
        sc.capsule("bone", BONE, J, E - 0.02 * (E - J) / np.linalg.norm(E - J), 0.0105, name="humerus")
        W = E + p.forearm_length * u
        joints[kw] = W
        Rf = frame_from_axis(W - E)
        cf = 0.5 * (E + W)
        semi = np.array([0.5 * w_fa, 0.5 * p.forearm_length + 0.012, 0.5 * d_fa])
        _layers(
            sc,
            "super",
            cf,
            semi,
            (2.0, 6.0, 2.0),
            Rf,
            thick=(ts, tf_arm),
            tissues=("skin", "fat", "muscle"),
            name="forearm",
        )
        forearm_info[side] = (cf, Rf)
        L = p.forearm_length
        zb = -0.06 * d_fa
        rb = 0.0058 * w_fa / 0.068
        for name, xs in (("ulna", side * 0.22 * w_fa), ("radius", -side * 0.22 * w_fa)):
            q0 = cf + Rf @ np.array([xs, -0.47 * L, zb])
            q1 = cf + Rf @ np.array([xs, 0.45 * L, zb])
            sc.capsule("bone", FOREARM_BONE, q0, q1, rb, name=name)
        hand_c = W + 0.085 * u + np.array([0.0, 0.0, 0.016 - W[2]])
        _layers(
            sc,
            "ellipsoid",
            hand_c,
            (0.042, 0.085, 0.016),
            frame_from_axis(u),
            thick=(ts, 0.002),
            tissues=("skin", "fat", "muscle"),
            name="hand",
        )

    # extensors of the forearm (ARUS Table II), both arms
    z_fat_in = 0.5 * d_fa - ts - tf_arm
    half_in = 0.5 * w_fa - ts - tf_arm
    zb = -0.06 * d_fa
    rb = 0.0058 * w_fa / 0.068
    bone_top = zb + rb
    for side in (1, -1):
        cf, Rf = forearm_info[side]
        L = p.forearm_length
        for tissue, xf, sx in (
            ("extensor_carpi_ulnaris", 0.30, 0.085),
            ("extensor_digiti_minimi", 0.11, 0.055),
            ("extensor_digitorum", -0.07, 0.095),
            ("extensor_carpi_radialis_brevis", -0.27, 0.08),
        ):
            xm = side * xf * w_fa
            ztop = z_fat_in * float(np.sqrt(max(0.0, 1.0 - (xm / half_in) ** 2)))
            # the belly sits between the fat and the bones, leaving ~1 mm of muscle fascia each side
            zc_m = 0.5 * (ztop + bone_top)
            sz = max(0.0015, 0.5 * (ztop - bone_top) - 0.001)
            c = cf + Rf @ np.array([xm, -0.10 * L, zc_m])
            sc.ellipsoid(
                tissue,
                IN_MUSCLE,
                c,
                (sx * w_fa, 0.34 * L, sz),
                Rf,
                name=f"{tissue}{'_left' if side > 0 else '_right'}",
            )
    cfl, Rfl = forearm_info[1]
    land["left_forearm_centre"] = cfl
    land["left_forearm_axis"] = Rfl[:, 1].copy()

    # ---- legs -----------------------------------------------------------------------------------------
    r_th = p.thigh_radius
    r_kn = 0.058 * (1 + 0.012 * db) * sh**0.5
    r_calf = 0.052 * (1 + 0.015 * db) * sh**0.5
    x_h = 0.236 * hw
    for side, kh, kk, ka in ((1, 11, 13, 15), (-1, 12, 14, 16)):
        Hj = np.array([side * x_h, Y(0.52), 0.5 * hipd])
        joints[kh] = Hj
        T0 = np.array([side * x_h, Y(0.505), r_th])
        M = np.array([side * (x_h + 0.006), Y(0.40), 0.92 * r_th])
        K = np.array([side * (x_h + 0.012), Y(0.285), r_kn])
        A = np.array([side * (x_h + 0.018), Y(0.04), 0.045])
        joints[kk] = K
        joints[ka] = A
        _layers(
            sc,
            "capsule",
            T0,
            M,
            float(r_th),
            thick=(ts, 1.1 * tf, tm),
            tissues=("skin", "fat", "muscle"),
            name="thigh",
        )
        _layers(
            sc,
            "capsule",
            M,
            K,
            float(0.5 * (r_th + r_kn)),
            thick=(ts, 1.0 * tf, tm),
            tissues=("skin", "fat", "muscle"),
            name="thigh",
        )
        _layers(
            sc,
            "capsule",
            K,
            A + np.array([0.0, 0.03, 0.005]),
            float(r_calf),
            thick=(ts, 0.7 * tf, tm),
            tissues=("skin", "fat", "muscle"),
            name="calf",
        )
        _layers(
            sc,
            "ellipsoid",
            (A[0], Y(0.02) - 0.01, 0.10),
            (0.045, 0.035, 0.10),
            None,
            thick=(ts, 0.003),
            tissues=("skin", "fat", "muscle"),
            name="foot",
        )
        troch = np.array([side * (x_h + 0.035), Y(0.505), 0.88 * r_th])
        sc.capsule("bone", BONE, Hj, Hj, 0.023, name="femoral_head")
        sc.capsule("bone", BONE, Hj, troch, 0.015, name="femoral_neck")
        sc.capsule("bone", BONE, troch, K + np.array([0.0, 0.02, 0.0]), 0.0135, name="femur")
        sc.capsule("bone", BONE, K - (0, 0.03, 0.005), A + np.array([0.0, 0.03, 0.0]), 0.012, name="tibia")
        # femoral vein (medial) and artery (lateral) in the femoral triangle, ~3 cm under the skin
        v0 = np.array([side * (x_h - 0.012), Y(0.515), 2 * r_th - ts - 1.1 * tf - 0.022])
        v1 = np.array([side * (x_h - 0.02), Y(0.42), 1.84 * r_th - ts - 1.1 * tf - 0.030])
        v2 = np.array([side * (x_h - 0.01), Y(0.33), 1.1 * r_th])
        sc.polyline("vein", VESSEL, (v0, v1, v2), 0.0065, name=f"femoral_vein_{'left' if side > 0 else 'right'}")
        sc.polyline(
            "blood",
            VESSEL,
            (
                v0 + np.array([side * 0.014, 0, 0]),
                v1 + np.array([side * 0.014, 0, 0]),
                v2 + np.array([side * 0.012, 0, 0]),
            ),
            0.0042,
            name="femoral_artery",
        )
        land[f"femoral_vein_{'left' if side > 0 else 'right'}"] = v1

    # ---- spine stations, sternum depth and the rib paths (geometry only; painted further down) --------
    r_rib = 0.0055
    y_t1 = 0.035 * sh
    pitch_l = 0.036 * sh
    y_t12 = y_t1 - 11 * p.rib_spacing
    y_l5 = y_t12 - 5 * pitch_l

    def st_in(y: float) -> float:
        """Depth of the sternum's centre under the skin at station y (its front 1 mm under the fat)."""
        return ts + fat_x(0.0, y) + 0.0075

    ribs = _rib_paths(p, sc, fat, fat_x, st_in, y_t1, r_rib)

    def rib_y(k: int, side: int, x: float) -> float:
        """Station y of the centre line of rib ``k`` where its anterior part crosses |x| (anatomical)."""
        return float(rib_cross(ribs[(k, side)], abs(x))[1])

    # ---- thoracic cavity ------------------------------------------------------------------------------
    cav = ts + fat(Y(0.72)) + tm + 2 * r_rib + 0.003
    y_ch = Y(0.72)
    # chest wall: a shell of intercostal muscle as thick as the ribs under the muscle layer, so that the
    # pleura (lung surface) lies behind the ribs and not between them
    sc.trunk("muscle", masks(4), ts + tm, Y(0.64), 0.0, fat=tf, name="intercostal_muscle", medial_width=w_ps)
    sc.trunk(
        "soft_tissue",
        masks(3),
        ts + tm + 2 * r_rib + 0.002,
        Y(0.64),
        0.0,
        fat=tf,
        name="thoracic_cavity",
        medial_width=w_ps,
    )
    a_in, bt_in, zc_ch = sc.trunk_section(y_ch, cav)
    bb_in = zc_ch - cav

    # Landmarks of the left anterior chest. Midclavicular line (MCL): half-way between the midline at
    # the sternal notch and the shoulder keypoint (the acromion's vertical projection), as in Bickley,
    # Bates' Guide to Physical Examination (12th ed., ch. 9) and Tang et al.'s keypoint geometry.
    x_mcl = 0.5 * (0.5 * sw - 0.03)
    # parasternal line: just lateral of the sternal edge (sternum body ≈ 3 cm wide, Gray's 41st ed.)
    x_ps = 0.028
    y_ics = {k: 0.5 * (rib_y(k, 1, x_ps) + rib_y(k + 1, 1, x_ps)) for k in (2, 3, 4, 5, 6)}

    # Parasternal chest wall. Medial of the MCL the pectoralis major thins to its sternocostal origin
    # and the costal cartilages rise to the sternum's depth (Moore's Clinically Oriented Anatomy 8th ed.,
    # ch. 4, "Thoracic wall"); behind the cartilages lie only the transversus thoracis and the
    # endothoracic fascia. So over the 3rd–6th cartilages the pericardium may come up to 2 mm behind
    # the cartilages' posterior surface: the wall's muscle deeper than that becomes loose tissue that the
    # heart, lungs and mediastinum fill. Echocardiography puts the anterior RV wall 2–4 cm under the
    # skin at the left parasternal window (Lang et al. 2015, JASE 28:1, parasternal long-axis view).
    cart_depth = 0.0
    for k in (4, 5, 6):
        q = rib_cross(ribs[(k, 1)], x_ps)
        cart_depth = max(cart_depth, z_ant(x_ps, float(q[1])) - float(q[2]) + 0.005)
    d_front = cart_depth + 0.002 - ts - fat_x(x_ps, y_ics[4])  # wall below the fat (pectoral origin + cartilage)
    x_w0, x_w1 = -0.016, x_mcl - 0.012
    y_w0, y_w1 = rib_y(6, 1, x_ps), rib_y(3, 1, x_ps)
    Rw, front_pt = _chest_frame(sc, z_ant, 0.5 * (x_w0 + x_w1), 0.5 * (y_w0 + y_w1))

    def wall_front(x: float, y: float) -> float:
        """Height of the parasternal wall's inner surface (the front of the carve) at (x, y)."""
        return z_ant(x, y, ts + fat_x(x, y) + d_front)

    n_w = Rw[:, 2]
    zf = wall_front(0.5 * (x_w0 + x_w1), 0.5 * (y_w0 + y_w1))
    c_front = np.array([0.5 * (x_w0 + x_w1), 0.5 * (y_w0 + y_w1), zf])
    sc.superellipsoid(
        "soft_tissue",
        masks(3),
        c_front - 0.035 * n_w,
        (0.5 * (x_w1 - x_w0), 0.5 * (y_w1 - y_w0), 0.035),
        (4.0, 4.0, 8.0),
        Rw,
        name="parasternal_wall",
    )
    del front_pt

    y_ap = 0.03 * sh
    y_base = Y(0.672)
    for side in (1, -1):
        shrink = 0.92 if side > 0 else 1.0  # the left lung is smaller (cardiac notch)
        sc.superellipsoid(
            "lung",
            ORGAN,
            # the lungs fill the rib cage: whatever pokes past the cavity is clipped by the muscle layer
            # (organs may not overwrite it) and cut by the ribs painted later
            (side * (0.5 * a_in + 0.004), 0.5 * (y_ap + y_base), zc_ch + 0.5 * (bt_in - bb_in)),
            (shrink * (0.5 * a_in + 0.006), 0.5 * (y_ap - y_base), 0.5 * (bt_in + bb_in) + 0.004),
            (2.3, 2.6, 2.3),
            name=f"lung_{'left' if side > 0 else 'right'}",
        )

    # Diaphragm. Supine, in expiration, the right dome rises to the 5th rib and the left dome to the 5th
    # intercostal space; the lungs' inferior borders run at the 6th rib in the MCL, the 8th rib in the
    # midaxillary line and the 10th rib beside the spine (Moore's 8th ed., ch. 4, "Surface anatomy of
    # the pleurae and lungs"; Gray's 41st ed., ch. 55). Each dome is an ellipsoid through those lines;
    # below it the lung gives way to the abdomen (liver on the right, stomach and spleen on the left).
    domes: dict[int, float] = {}
    z_domes: dict[int, float] = {}
    for side in (1, -1):
        x_top = side * min(x_mcl, 0.6 * a_in)
        y_top = rib_y(5, side, x_mcl) if side < 0 else 0.5 * (rib_y(5, side, x_mcl) + rib_y(6, side, x_mcl))
        domes[side] = y_top
        y_ant = rib_y(6, side, x_mcl)
        y_lat = float(ribs[(8, side)][np.argmax(np.abs(ribs[(8, side)][:, 0])), 1])
        y_post = float(ribs[(10, side)][2, 1]) if (10, side) in ribs else y_t1 - 9 * p.rib_spacing
        sy = 0.14
        z_f = z_ant(x_top, y_ant, cav)
        z_b = cav
        u_a = float(np.sqrt(1 - (1 - min(0.95, (y_top - y_ant) / sy)) ** 2))
        u_p = float(np.sqrt(1 - (1 - min(0.95, (y_top - y_post) / sy)) ** 2))
        sz = (z_f - z_b) / (u_a + u_p)
        z0 = z_f - u_a * sz
        u_l = float(np.sqrt(1 - (1 - min(0.95, (y_top - y_lat) / sy)) ** 2))
        sx = (a_in - abs(x_top)) / u_l
        z_domes[side] = z0
        sc.ellipsoid(
            "soft_tissue",
            masks(5),
            (x_top, y_top - sy, z0),
            (sx, sy, sz),
            name=f"diaphragm_{'left' if side > 0 else 'right'}",
        )
    land["diaphragm_dome_right"] = np.array([-min(x_mcl, 0.6 * a_in), domes[-1], z_domes[-1]])
    land["diaphragm_dome_left"] = np.array([min(x_mcl, 0.6 * a_in), domes[1], z_domes[1]])

    # liver: right lobe under the right dome of the diaphragm (its top 6 mm under the dome, the
    # diaphragm's thickness), left lobe across the midline
    ls = p.liver_scale
    semi_y_lv = 0.078 * ls * sh
    y_lv = domes[-1] - 0.006 - semi_y_lv + p.liver_dy
    a_lv, bt_lv, zc_lv = sc.trunk_section(y_lv, cav - 0.004)
    bb_lv = zc_lv - (cav - 0.004)
    semi_lv = (0.56 * a_lv * ls**0.5, semi_y_lv, 0.9 * min(bt_lv, bb_lv) * ls**0.3)
    c_lv = (-0.42 * a_lv + p.liver_dx, y_lv, zc_lv + 0.05 * bt_lv)
    sc.superellipsoid("liver", ORGAN, c_lv, semi_lv, (2.4, 2.2, 2.2), name="liver")
    sc.ellipsoid(
        "liver",
        ORGAN,
        (0.22 * a_lv + p.liver_dx, y_lv + 0.015, zc_lv + 0.4 * bt_lv),
        (0.42 * a_lv * ls, 0.05 * ls * sh, 0.28 * bt_lv),
        name="liver_left_lobe",
    )
    land["liver"] = np.array(c_lv)

    # Heart (Gray's 41st ed., ch. 57; Moore's 8th ed., ch. 4 "Surface anatomy of the heart"): ≈ 12 cm
    # base to apex, 8.5 cm across, 6 cm antero-posterior. The apex lies behind the left 5th intercostal
    # space at or just medial of the MCL (≈ 9 cm from the median plane); the long axis runs from the
    # base (behind the sternum at the 3rd costal cartilages) to the apex: left, inferior and anterior,
    # at ``heart_azimuth`` / ``heart_elevation``. Its sternocostal surface (mostly right ventricle)
    # lies against the chest wall at the left parasternal 4th–5th spaces.
    g = p.heart_scale * float(np.clip(np.sqrt(td * tw / (0.22 * 0.32)), 0.85, 1.15))
    W_, L_, D_ = 0.043 * g, 0.060 * g, 0.034 * g
    az, el = p.heart_azimuth, p.heart_elevation
    axis = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
    Rh = frame_from_axis(axis)
    apex_x = x_mcl - 0.005 + p.heart_dx
    apex_y = 0.5 * (rib_y(5, 1, apex_x) + rib_y(6, 1, apex_x)) + p.heart_dy
    dims = np.array([W_, L_, D_])
    peri = dims + 0.0025
    cxy = np.array([apex_x, apex_y]) - L_ * axis[:2]
    # depth: the pericardium touches the parasternal wall in the 4th and 5th spaces (heart against the
    # chest wall at the window); where it would poke further forward the wall clips it
    zc_need = []
    for yk in (y_ics[4], y_ics[5]):
        h = _ellipsoid_top(Rh, peri, x_ps + 0.004 - cxy[0], yk - cxy[1])
        if h is not None:
            zc_need.append(wall_front(x_ps + 0.004, yk) + 0.001 - h)
    zhc = (max(zc_need) if zc_need else wall_front(x_ps, y_ics[4]) - D_) + p.heart_dz
    ch = np.array([cxy[0], cxy[1], zhc])
    land["heart"] = ch
    land["heart_axis"] = axis
    land["heart_apex"] = ch + L_ * axis
    land["heart_base"] = ch - 0.75 * L_ * axis

    def z_vb(y: float) -> tuple[float, float]:
        """Centre height and radius of the vertebral body at station y."""
        if y > y_t1:
            return zn - 0.012, 0.0095
        if y > y_t12:
            return ts + fat(y) + 0.050 + 0.015, 0.015
        f = float(np.clip((y_t12 - y) / (y_t12 - y_l5), 0.0, 1.0))
        r = 0.017 + 0.005 * f
        return ts + fat(y) + 0.055 + r + 0.01 * f, r

    # Mediastinum: between the lungs from the sternum to the vertebral bodies (Gray's 41st ed., ch. 56);
    # the heart sits in it, the oesophagus and the descending aorta behind it, no lung in front of the
    # spine. Then the cardiac notch of the left lung and the pleura's cardiac notch: the lung-free bare
    # area of pericardium behind the left 4th–5th intercostal spaces from the sternal edge outwards
    # (Moore's 8th ed., ch. 4: the left pleura deviates laterally at the 4th cartilage; the area of
    # superficial cardiac dullness) — the acoustic window of the parasternal views.
    e_peri = np.sqrt(((Rh * peri) ** 2).sum(axis=1))
    y_med_top = float(ch[1] + e_peri[1]) + 0.01
    y_med_bot = min(domes[1], domes[-1]) - 0.04
    zv6, rv6 = z_vb(float(ch[1]))
    z_med_lo = zv6 + rv6
    z_med_hi = z_ant(0.0, float(ch[1]), st_in(float(ch[1])))
    sc.superellipsoid(
        "soft_tissue",
        IN_ORGAN,
        (0.004, 0.5 * (y_med_top + y_med_bot), 0.5 * (z_med_lo + z_med_hi)),
        (0.028, 0.5 * (y_med_top - y_med_bot), 0.5 * (z_med_hi - z_med_lo)),
        (4.0, 4.0, 4.0),
        name="mediastinum",
    )
    # the bed of the heart: the lungs' mediastinal surfaces lie on the pericardium, not inside it
    sc.ellipsoid("soft_tissue", IN_ORGAN, ch, tuple(peri + 0.004), Rh, name="mediastinum")
    x_n0, x_n1 = -0.012, 0.058
    y_n0, y_n1 = rib_y(6, 1, x_ps) + 0.002, rib_y(4, 1, x_ps) + 0.004
    Rn, _ = _chest_frame(sc, z_ant, 0.5 * (x_n0 + x_n1), 0.5 * (y_n0 + y_n1))
    cn = np.array([0.5 * (x_n0 + x_n1), 0.5 * (y_n0 + y_n1), 0.0])
    cn[2] = wall_front(float(cn[0]), float(cn[1])) + 0.004
    sc.superellipsoid(
        "soft_tissue",
        IN_ORGAN,
        cn - 0.03 * Rn[:, 2],
        (0.5 * (x_n1 - x_n0), 0.5 * (y_n1 - y_n0), 0.03),
        (3.0, 3.0, 6.0),
        Rn,
        name="cardiac_notch",
    )
    land["cardiac_window"] = np.array([x_ps, 0.5 * (y_ics[4] + y_ics[5]), wall_front(x_ps, y_ics[4])])

    # great vessels
    base = ch + Rh @ (np.array([0.0, -0.75, 0.05]) * dims)
    zv12, rv12 = z_vb(y_t12)
    zv4, rv4 = z_vb(y_l5 + pitch_l)
    zv4t, rv4t = z_vb(y_t1 - 3 * p.rib_spacing)
    aorta_pts = [
        base,
        (0.0, -0.05 * sh, base[2] + 0.005),
        (0.014, -0.03 * sh, 0.5 * (base[2] + zv4t + rv4t)),
        # descending thoracic aorta: left of the vertebral bodies, then in front of the lumbar spine
        (rv4t + 0.024, -0.07 * sh, zv4t + 0.3 * rv4t),
        (rv12 + 0.020, y_t12, zv12 + 0.6 * rv12),
        (0.014, y_l5 + pitch_l, zv4 + rv4 + 0.012),
    ]
    sc.polyline("aorta", VESSEL, aorta_pts[:3], 0.0135 * g, name="aorta")
    ivc_top = ch + Rh @ (np.array([0.55, -0.75, -0.1]) * dims)
    sc.polyline(
        "vein",
        VESSEL,
        (ivc_top, (-0.022, y_t12 - 0.02, zv12 + rv12 + 0.02), (-0.018, y_l5 + pitch_l, zv4 + rv4 + 0.016)),
        0.0105,
        name="inferior_vena_cava",
    )
    land["aorta_bifurcation"] = np.array(aorta_pts[-1], dtype=np.float64)
    # the heart after the great vessels, so that it closes over the aortic root and the caval inflow
    # The inferior (acute) margin: the right ventricle's diaphragmatic border runs almost horizontally
    # from the apex to the right 6th costal cartilage (Moore's 8th ed., ch. 4, "Surface anatomy of the
    # heart"; Gray's 41st ed., ch. 57), which an ellipsoid along the long axis cannot follow — its lower
    # edge curves up medially and leaves the left parasternal 5th space without heart. A flattened lobe
    # along that border (pericardium, myocardium and the right ventricle's inferior recess) fills it; its
    # front lies against the parasternal wall of the 5th space, like the main body's in the 4th.
    apex = ch + L_ * axis
    r_end = np.array([-0.012, rib_y(6, -1, 0.012) + 0.006])
    a_end = apex[:2] - 0.012 * axis[:2] / max(float(np.linalg.norm(axis[:2])), 1e-9)
    mid = 0.5 * (a_end + r_end)
    d_lobe = a_end - r_end
    half_len = 0.5 * float(np.linalg.norm(d_lobe))
    lobe_semi = np.array([0.017 * g, half_len, 0.6 * D_])  # local x: up the chest, y: along the border
    R_lobe = frame_from_axis((float(d_lobe[0]), float(d_lobe[1]), 0.0))
    h_lobe = _ellipsoid_top(R_lobe, lobe_semi + 0.0025, x_ps + 0.004 - mid[0], y_ics[5] - mid[1])
    if h_lobe is None:  # the 5th space lies off the lobe: its centre column touches the wall instead
        h_lobe = float(lobe_semi[2] + 0.0025)
    z_lobe = wall_front(x_ps + 0.004, y_ics[5]) + 0.001 - h_lobe + p.heart_dz
    c_lobe = np.array([mid[0], mid[1], z_lobe])
    land["heart_inferior_margin"] = c_lobe
    sc.ellipsoid("pericardium", ORGAN, ch, tuple(peri), Rh, name="pericardium")
    sc.ellipsoid("pericardium", ORGAN, c_lobe, tuple(lobe_semi + 0.0025), R_lobe, name="pericardium")
    sc.ellipsoid("myocardium", ORGAN, ch, (W_, L_, D_), Rh, name="myocardium")
    sc.ellipsoid("myocardium", ORGAN, c_lobe, tuple(lobe_semi), R_lobe, name="myocardium")
    # Chambers in the heart's frame (local +y base → apex, +z anterior, +x = the subject's right and
    # inferior, see frame_from_axis): the right ventricle anterior and to the right of the left
    # ventricle with the septum between them, the left ventricle forming the apex and the left border,
    # the atria at the base, posterior, the left atrium the most posterior chamber (Gray's 41st ed.,
    # ch. 57; Moore's 8th ed., ch. 4).
    chambers = {
        "left_ventricle": ((-0.30, 0.15, -0.22), (0.37, 0.58, 0.46)),
        "right_ventricle": ((0.52, 0.11, 0.30), (0.30, 0.48, 0.28)),
        "left_atrium": ((-0.27, -0.67, -0.30), (0.36, 0.23, 0.39)),
        "right_atrium": ((0.50, -0.61, 0.10), (0.32, 0.23, 0.38)),
    }
    for cname, (cc, cs) in chambers.items():
        c = ch + Rh @ (np.array(cc) * dims)
        sc.ellipsoid("blood", ORGAN, c, tuple(np.array(cs) * dims), Rh, name=cname)
        land[cname] = c
    # the right ventricle's inferior recess, inside the lobe's 4 mm wall (the RV free wall is 3–5 mm)
    sc.ellipsoid("blood", ORGAN, c_lobe, tuple(np.maximum(lobe_semi - 0.004, 0.002)), R_lobe, name="right_ventricle")
    # the descending aorta after the heart: it runs behind the left atrium, beside the spine
    sc.polyline("aorta", VESSEL, aorta_pts[2:], 0.011, name="aorta")
    # ---- breasts --------------------------------------------------------------------------------------
    # Supine, the breast flattens towards the chest wall and falls away from the midline (prone-to-supine
    # MRI: the tissue moves outward from the sagittal midline and towards the chest wall; Wang et al.
    # 2020, Sci Rep 10:4858). The magnitudes are this model's choice, growing with the projection: the
    # mound's centre moves BREAST_SUPINE_SHIFT × projection laterally, its height drops by a fifth and
    # its base widens by 15 %, which keeps the medial slope off the left parasternal windows.
    bp = p.breast_projection
    for side in (1, -1):
        shift = BREAST_SUPINE_SHIFT * bp if bp > 0.012 else 0.0
        xb, yb = side * (0.30 * tw + shift), Y(0.72)
        zs = z_ant(xb, yb)
        if bp > 0.012:
            semi = np.array([1.15 * (0.062 + 0.4 * bp), 0.058 + 0.3 * bp, 0.8 * 1.3 * bp])
            _layers(
                sc,
                "ellipsoid",
                (xb, yb, zs - 0.3 * bp),
                semi,
                None,
                thick=(ts,),
                tissues=("skin", "fat"),
                name="breast_mound",
            )
            sc.ellipsoid(
                "breast",
                IN_FAT,
                (xb, yb, zs + 0.1 * bp),
                (1.15 * (0.045 + 0.3 * bp), 0.045 + 0.2 * bp, 0.8 * 0.8 * bp),
                name="breast",
            )
        else:
            sc.ellipsoid(
                "breast",
                IN_FAT,
                (xb, yb, zs - ts - 0.5 * fat(yb)),
                (0.016, 0.016, max(0.0015, 0.35 * fat(yb))),
                name="breast",
            )

    # kidneys (posterior, either side of the spine; the right one lower), with renal-sinus fat
    k_scale = p.kidney_scale
    for side in (1, -1):
        yk = Y(0.61) + (0.0 if side > 0 else -0.014) + p.kidney_dy
        zvk, rvk = z_vb(yk)
        ksemi = np.array([0.027, 0.054, 0.021]) * k_scale
        ck = np.array([side * (rvk + 0.045 * k_scale + 0.012), yk, ts + fat(yk) + 0.040 + ksemi[2]])
        Rk = rotz(side * 0.25) @ rotx(0.25)
        sc.ellipsoid("kidney", ORGAN, ck, tuple(ksemi), Rk, name=f"kidney_{'left' if side > 0 else 'right'}")
        sc.ellipsoid(
            "fat",
            IN_ORGAN,
            ck + Rk @ np.array([-side * 0.25 * ksemi[0], 0, 0]),
            tuple(ksemi * (0.38, 0.6, 0.4)),
            Rk,
            name="renal_sinus",
        )
        land[f"kidney_{'left' if side > 0 else 'right'}"] = ck
    # neck organs: trachea (air), thyroid, carotids, jugular veins
    z_neck_in = zn + r_neck - ts - 0.6 * tf
    z_tr = z_neck_in - 0.027
    sc.polyline(
        "air",
        VESSEL,
        ((0.0, 0.115 * sh, z_tr), (0.0, 0.0, z_tr - 0.012), (0.0, -0.06 * sh, zc_ch + 0.02)),
        0.009,
        name="trachea",
    )
    for side in (1, -1):
        c = np.array([side * 0.0195, 0.045 * sh, z_tr + 0.002])
        sc.ellipsoid("thyroid", ORGAN, c, (0.0095, 0.023 * sh, 0.009), rotz(-side * 0.12), name="thyroid")
        sc.polyline(
            "blood",
            VESSEL,
            ((side * 0.031, 0.115 * sh, zn + 0.004), (side * 0.028, -0.005, zn)),
            0.0036,
            name="carotid",
        )
        sc.polyline(
            "vein",
            VESSEL,
            ((side * 0.041, 0.11 * sh, zn + 0.012), (side * 0.038, -0.005, zn + 0.008)),
            0.0052,
            name="jugular",
        )
    sc.ellipsoid("thyroid", ORGAN, (0.0, 0.035 * sh, z_tr + 0.0105), (0.012, 0.0065, 0.003), name="thyroid_isthmus")
    land["thyroid"] = np.array([0.0, 0.045 * sh, z_tr])

    # ---- bones of the trunk ---------------------------------------------------------------------------
    # spine: cartilage column (discs), vertebral bodies, spinous processes, spinal cord
    y_c = 0.115 * sh
    stations = [y_c, y_t1]
    stations += [y_t1 - k * p.rib_spacing for k in range(1, 12)]
    stations += [y_t12 - k * pitch_l for k in range(1, 6)]
    col = [(0.0, y, z_vb(y)[0]) for y in np.linspace(y_c, y_l5 - 0.01, 24)]
    for k in range(len(col) - 1):
        r = 0.95 * min(z_vb(col[k][1])[1], z_vb(col[k + 1][1])[1])
        sc.capsule("cartilage", BONE, col[k], col[k + 1], r, name="intervertebral_discs")
    n_cerv = 6
    for y in np.linspace(y_c, y_t1, n_cerv + 1)[:-1]:
        zv, rv = z_vb(float(y))
        h = (y_c - y_t1) / n_cerv
        sc.superellipsoid(
            "bone",
            masks(3, 4, 5, 6),
            (0, y - 0.4 * h, zv),
            (rv, 0.36 * h, rv),
            (2.0, 6.0, 2.0),
            name="vertebra",
        )
    for k, y in enumerate(stations[1:]):
        pitch = p.rib_spacing if k < 12 else pitch_l
        zv, rv = z_vb(float(y))
        disc = 0.28 * pitch
        # vertebral body: a short round cylinder (superellipsoid), the cartilage column shows between
        sc.superellipsoid(
            "bone",
            masks(3, 4, 5, 6),
            (0, y, zv),
            (rv, 0.5 * (pitch - disc), rv),
            (2.0, 6.0, 2.0),
            name="vertebra",
        )
        z_sp = ts + fat(float(y)) + 0.008
        sc.capsule("bone", BONE, (0, y, zv - rv - 0.012), (0, y - 0.3 * pitch, z_sp), 0.0048, name="spinous_process")
        for side in (1, -1):
            sc.capsule(
                "bone",
                BONE,
                (side * 0.006, y, zv - rv - 0.006),
                (side * 0.032, y - 0.1 * pitch, zv - rv),
                0.005,
                name="transverse_process",
            )
    cord = [(0.0, y, z_vb(y)[0] - z_vb(y)[1] - 0.009) for y in np.linspace(y_c, y_t12 - 2 * pitch_l, 12)]
    sc.polyline("spinal_cord", VESSEL, cord, 0.0055, name="spinal_cord")
    land["spine_t12"] = np.array([0.0, y_t12, zv12])

    # sternum (manubrium + body), xiphoid cartilage
    y_st = np.array([-0.004, -0.05, -0.10, -0.15, -0.19]) * sh
    pts = [np.array([0.0, y, z_ant(0.0, y, st_in(y))]) for y in y_st]
    for k in range(len(pts) - 1):
        half_w = 0.026 if k == 0 else 0.016
        seg = pts[k + 1] - pts[k]
        sc.superellipsoid(
            "bone",
            BONE,
            0.5 * (pts[k] + pts[k + 1]),
            (half_w, 0.5 * float(np.linalg.norm(seg)) + 0.004, 0.0065),
            (3.0, 3.0, 2.0),
            frame_from_axis(seg),
            name="sternum",
        )
    sc.ellipsoid("cartilage", BONE, pts[-1] + (0, -0.02 * sh, -0.002), (0.011, 0.022, 0.004), name="xiphoid")
    land["sternum"] = pts[2]
    y_xiph = float(pts[-1][1])

    # ribs: curved tubes following the chest wall, descending anteriorly, with costal cartilage
    for (k, _side), ptsr in ribs.items():
        cart_x = _rib_cart_x(k, p.n_ribs)
        for m in range(len(ptsr) - 1):
            xm = 0.5 * abs(ptsr[m][0] + ptsr[m + 1][0])
            frac = m / (len(ptsr) - 1)
            is_cart = (k <= 7 and xm < cart_x) or (cart_x == -1.0 and frac > 0.72)
            sc.capsule(
                "cartilage" if is_cart else "bone",
                BONE,
                ptsr[m],
                ptsr[m + 1],
                0.005 if is_cart else r_rib,
                name=f"rib_{k}",
            )
    land["xiphoid"] = np.array([0.0, y_xiph, z_ant(0.0, y_xiph)])
    # clavicles and scapulae
    for side in (1, -1):
        c0 = np.array([side * 0.024, 0.004, z_ant(0.02, 0.0, st_in(0.0)) - 0.002])
        c1 = np.array([side * 0.09 * sw / 0.39, 0.008, z_ant(0.09, 0.008, ts + fat(0.008) + 0.007)])
        c2 = np.array([side * (0.5 * sw - 0.025), 0.012 * sh, 0.45 * td + 0.035])
        sc.polyline("bone", BONE, (c0, c1, c2), 0.0065, name="clavicle")
        sc.superellipsoid(
            "bone",
            BONE,
            (side * 0.10 * sw / 0.39, -0.08 * sh, ts + fat(-0.08 * sh) + 0.6 * tm + 0.004),
            (0.045, 0.07 * sh, 0.004),
            (2.0, 2.0, 2.0),
            rotz(side * 0.2),
            name="scapula",
        )
    # pelvis: iliac wings, sacrum, pubis
    for side in (1, -1):
        n_il = np.array([-side * 0.75, 0.0, 0.66])
        sc.ellipsoid(
            "bone",
            BONE,
            (side * 0.29 * hw, Y(0.575), 0.45 * hipd),
            (0.055, 0.05 * sh, 0.0075),
            frame_from_axis((0, 1, 0), up=n_il),
            name="iliac_wing",
        )
    sc.ellipsoid(
        "bone",
        BONE,
        (0.0, Y(0.545), ts + fat(Y(0.545)) + 0.045),
        (0.045, 0.055 * sh, 0.014),
        rotx(-0.5),
        name="sacrum",
    )
    zp = 2 * 0.5 * hipd - ts - fat(Y(0.50)) - 0.025
    sc.polyline(
        "bone",
        BONE,
        ((-0.07, Y(0.515), zp - 0.02), (0.0, Y(0.50), zp), (0.07, Y(0.515), zp - 0.02)),
        0.009,
        name="pubis",
    )

    # ---- posture and the organ boxes --------------------------------------------------------------
    R = posture_rotation(p)
    prims = sc.finalise(R)
    joints = joints @ R.T
    for key, v in list(land.items()):
        land[key] = (R @ v) if v.shape == (3,) else v
    del prims
    regions.update(sc.regions())
    rib_lines = {f"rib_{k}_{'left' if side > 0 else 'right'}": P @ R.T for (k, side), P in ribs.items()}
    return BodyModel(scene=sc, joints=joints, regions=regions, landmarks=land, ribs=rib_lines)
