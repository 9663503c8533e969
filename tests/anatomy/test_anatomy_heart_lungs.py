"""Placement of the heart, lungs and diaphragm against adult anatomy, over subjects of every split.

Rules (cited in :mod:`rus_gym.anatomy.model`): the apex lies behind the left 5th intercostal space at
or just medial of the midclavicular line (Moore's Clinically Oriented Anatomy 8th ed., ch. 4; Bickley,
Bates' Guide 12th ed.); the right ventricle is anterior and to the right of the left ventricle, the atria
posterior (Gray's 41st ed., ch. 57); the left parasternal 4th–5th spaces are lung-free (the cardiac
notch) with the pericardium 2–4 cm under the skin (Lang et al. 2015, parasternal views), the presternal
fat thinner than the pectoral (coronary CT, 2025); the supine breast leaves those windows flat; the lungs'
anterior bases lie at the 6th rib in the MCL and the right dome of the diaphragm is higher than the left.

Measured in the anatomical frame (posture roll and yaw set to 0, a rigid turn of the whole body) from
:func:`build_body` and a few small rasterised columns, without building whole subjects.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rus_gym.anatomy import SPLITS, draw_params
from rus_gym.anatomy.model import BodyModel, build_body, rib_cross
from rus_gym.anatomy.raster import column_tops
from rus_gym.anatomy.subject import VolumeSpec, rasterise_scene
from rus_gym.anatomy.tissues import label

IDS = [*range(0, 1000, 67), *range(1000, 1100, 13), *range(1100, 1200, 11)]  # 15 + 8 + 10 subjects
HEART = [label(n) for n in ("pericardium", "myocardium", "blood")]
LUNG = label("lung")


def _body(sid: int) -> BodyModel:
    return build_body(dataclasses.replace(draw_params(sid), roll=0.0, yaw=0.0))


@pytest.fixture(scope="module")
def bodies() -> dict[int, BodyModel]:
    return {i: _body(i) for i in IDS}


def _mcl(b: BodyModel) -> float:
    """x of the left midclavicular line: half-way from the notch midline to the left shoulder."""
    return 0.5 * float(b.joints[5][0])


def _rib_y(b: BodyModel, k: int, x: float, side: str = "left") -> float:
    return float(rib_cross(b.ribs[f"rib_{k}_{side}"], abs(x))[1])


def _space(b: BodyModel, x: float, y: float) -> int:
    """Intercostal space (k: between ribs k and k + 1, centre lines) at (x, y) on the left."""
    for k in range(1, 11):
        if _rib_y(b, k + 1, x) < y <= _rib_y(b, k, x):
            return k
    return -1


def _columns(b: BodyModel, x0: float, x1: float, y0: float, y1: float, spacing: float = 0.001):
    vol = rasterise_scene(b.scene, VolumeSpec("probe", (x0, y0, 0.0), (x1, y1, 0.40), spacing))
    z = vol.origin[2] + np.arange(vol.shape[2]) * vol.spacing[2]
    return vol, z


def window_stats(b: BodyModel) -> tuple[float, float]:
    """(skin-to-pericardium depth, lung-free fraction) over the left parasternal 4th–5th spaces."""
    x_ps = 0.028
    depths, free = [], []
    for k in (4, 5):
        yc = 0.5 * (_rib_y(b, k, x_ps) + _rib_y(b, k + 1, x_ps))
        vol, z = _columns(b, x_ps - 0.004, x_ps + 0.008, yc - 0.003, yc + 0.003)
        for i in range(vol.shape[0]):
            for j in range(vol.shape[1]):
                col = vol.labels[i, j]
                body = np.nonzero(col)[0]
                heart = np.nonzero(np.isin(col, HEART))[0]
                if len(heart) == 0:
                    free.append(False)
                    continue
                top = heart.max()
                free.append(not (col[top:] == LUNG).any())
                depths.append(z[body.max()] - z[top])
    return float(np.median(depths)) if depths else np.nan, float(np.mean(free))


def anterior_fat(b: BodyModel, x: float, y: float) -> float:
    """Thickness of the subcutaneous fat under the skin of the front at (x, y)."""
    vol, _ = _columns(b, x, x + 0.0005, y, y + 0.0005, spacing=0.0005)
    col = vol.labels[0, 0][::-1]  # from the top down
    k = 0
    while col[k] in (label("air"), label("skin")):
        k += 1
    n = 0
    while col[k + n] == label("fat"):
        n += 1
    return n * float(vol.spacing[2])


def window_slope_deg(b: BodyModel, k: int = 5) -> float:
    """Steepest left-right slope of the skin over the left parasternal space k, 2–6 cm from the midline."""
    y = 0.5 * (_rib_y(b, k, 0.028) + _rib_y(b, k + 1, 0.028))
    xs = np.linspace(0.02, 0.06, 9)
    sc = b.scene
    z = column_tops(xs, np.array([y]), np.ascontiguousarray(sc.prims), np.ascontiguousarray(sc.profile))[0]
    return float(np.degrees(np.arctan(np.abs(np.gradient(z, xs))).max()))


def lung_base(b: BodyModel, side: str) -> float:
    """Lowest station y with lung within 2 cm behind the inner chest wall in the MCL (anterior base)."""
    x = _mcl(b) * (1 if side == "left" else -1)
    vol, z = _columns(b, x - 0.0005, x + 0.0005, -0.30, 0.0, spacing=0.002)
    lab = vol.labels[0]
    ys = vol.origin[1] + np.arange(vol.shape[1]) * vol.spacing[1]
    hit = []
    for j in range(len(ys)):
        col = lab[j]
        wall = np.nonzero(np.isin(col, [label("muscle"), label("bone"), label("cartilage")]))[0]
        if len(wall) == 0:
            continue
        lung = np.nonzero(col == LUNG)[0]
        front = lung[lung < wall.max()] if len(lung) else lung
        if len(front) and z[wall.max()] - z[front.max()] < 0.02 + 0.0:
            hit.append(ys[j])
    return float(min(hit)) if hit else np.nan


def dome_profile(b: BodyModel, side: str) -> tuple[float, float]:
    """(lowest lung y, highest liver y) in the column of the dome's apex (mid-depth), right or left."""
    d = b.landmarks[f"diaphragm_dome_{side}"]
    vol, z = _columns(b, d[0] - 0.0005, d[0] + 0.0005, -0.30, 0.0, spacing=0.002)
    k = int(np.argmin(np.abs(z - d[2])))
    row = vol.labels[0, :, k]
    ys = vol.origin[1] + np.arange(vol.shape[1]) * vol.spacing[1]
    lung = ys[row == LUNG]
    liver = ys[row == label("liver")]
    return (float(lung.min()) if len(lung) else np.nan, float(liver.max()) if len(liver) else np.nan)


def test_ids_cover_the_splits():
    assert len(IDS) >= 30
    for name in ("train", "val", "test"):
        assert any(i in SPLITS[name] for i in IDS)


def test_apex_in_the_left_5th_space_near_the_midclavicular_line(bodies):
    for sid, b in bodies.items():
        a = b.landmarks["heart_apex"]
        assert _space(b, a[0], a[1]) == 5, sid
        assert -0.020 <= a[0] - _mcl(b) <= 0.010, (sid, a[0], _mcl(b))


def test_base_behind_the_3rd_costal_cartilage_and_axis_left_anterior_inferior(bodies):
    for sid, b in bodies.items():
        base = b.landmarks["heart_base"]
        assert abs(base[0]) < 0.035, sid
        assert _rib_y(b, 4, 0.02) - 0.01 < base[1] < _rib_y(b, 2, 0.02), sid
        ax = b.landmarks["heart_axis"]
        assert ax[0] > 0 and ax[1] < 0 and ax[2] > 0


def test_chambers_right_ventricle_right_and_anterior_atria_posterior(bodies):
    for sid, b in bodies.items():
        L = b.landmarks
        lv, rv, la, ra = (L[k] for k in ("left_ventricle", "right_ventricle", "left_atrium", "right_atrium"))
        assert rv[0] < lv[0] and rv[2] > lv[2], sid
        assert ra[0] < la[0], sid
        assert la[2] < lv[2] and ra[2] < rv[2] and la[2] < rv[2], sid
        # the septum: the heart's centre lies between the two ventricles across the long axis
        ax = L["heart_axis"]
        u = rv - lv
        u -= (u @ ax) * ax
        assert (rv - L["heart"]) @ u > 0 > (lv - L["heart"]) @ u


def test_parasternal_window_is_lung_free_and_2_to_4_cm_deep(bodies):
    depth = {}
    for sid, b in bodies.items():
        d, free = window_stats(b)
        assert free > 0.95, (sid, free)
        depth[sid] = d
        if draw_params(sid).bmi <= 33.0:
            assert 0.020 <= d <= 0.040, (sid, d, draw_params(sid).bmi)
    bmi = [draw_params(i).bmi for i in depth]
    assert np.corrcoef(bmi, list(depth.values()))[0, 1] > 0.6  # deeper with BMI


def test_presternal_fat_is_thinner_than_the_pectoral_as_on_coronary_ct(bodies):
    """Presternal fat on coronary CT: median 9 mm in men, 20 mm in women (Current Medical Imaging 21,
    e15734056362293, 2025); the pectoral fat at the midclavicular line is thicker."""
    men, women = [], []
    for sid, b in bodies.items():
        p = draw_params(sid)
        y = 0.5 * (_rib_y(b, 4, 0.028) + _rib_y(b, 5, 0.028))
        ps, mcl = anterior_fat(b, 0.0, y), anterior_fat(b, _mcl(b), y)
        assert 0.002 <= ps <= 0.044, (sid, ps)
        assert ps < 0.8 * mcl, (sid, ps, mcl)
        if 25.0 <= p.bmi <= 33.0:
            (women if p.sex == "female" else men).append(ps)
    assert len(men) >= 4 and len(women) >= 4
    assert 0.006 <= np.median(men) <= 0.013, men
    assert 0.012 <= np.median(women) <= 0.025, women
    assert np.median(women) > 1.3 * np.median(men)


def test_supine_breast_leaves_the_parasternal_windows_flat(bodies):
    """Supine, the breast falls laterally (Wang et al. 2020): over the left parasternal 4th and 5th spaces
    the skin stays within 25° of flat, so the probe's normal there does not turn away from the heart."""
    for sid, b in bodies.items():
        for k in (4, 5):
            assert window_slope_deg(b, k) <= 25.0, (sid, k, draw_params(sid).breast_projection)


@pytest.mark.xfail(reason="issue #14: the anterior-base measure is not yet validated", strict=False)
def test_anterior_lung_base_near_the_6th_rib(bodies):
    for sid, b in list(bodies.items())[::3]:
        y = lung_base(b, "right")
        x = -_mcl(b)
        assert _rib_y(b, 7, x, "right") - 0.01 < y < _rib_y(b, 5, x, "right"), (sid, y)


def test_diaphragm_dome_right_higher_lung_absent_below_it(bodies):
    for sid, b in list(bodies.items())[::3]:
        low_r, liver_top = dome_profile(b, "right")
        assert liver_top < low_r < liver_top + 0.035, (sid, low_r, liver_top)  # TODO #14: gap up to 3.2 cm
        assert b.landmarks["diaphragm_dome_right"][1] > b.landmarks["diaphragm_dome_left"][1]


def test_ood_subjects_build_and_keep_the_rules():
    for sid in range(1200, 1300, 12):
        b = _body(sid)
        a = b.landmarks["heart_apex"]
        assert _space(b, a[0], a[1]) in (4, 5, 6), sid
        _, free = window_stats(b)
        assert free > 0.9, sid


if __name__ == "__main__":  # the figures the README quotes: python tests/anatomy/test_anatomy_heart_lungs.py
    rows = []
    for sid in IDS:
        b, p = _body(sid), draw_params(sid)
        d, free = window_stats(b)
        y = 0.5 * (_rib_y(b, 4, 0.028) + _rib_y(b, 5, 0.028))
        ps, mcl = anterior_fat(b, 0.0, y), anterior_fat(b, _mcl(b), y)
        slope = max(window_slope_deg(b, k) for k in (4, 5))
        rows.append((p.sex, p.bmi, d, ps, mcl))
        print(f"{sid:5d} {p.sex:6s} BMI {p.bmi:4.1f}  window {100 * d:.1f} cm, lung-free {free:.2f}  "
              f"fat presternal {1000 * ps:4.1f} / MCL {1000 * mcl:4.1f} mm  skin slope {slope:4.1f}°")
    for sex in ("male", "female"):
        ps_ = [r[3] for r in rows if r[0] == sex]
        mcl_ = [r[4] for r in rows if r[0] == sex]
        print(f"{sex}: presternal fat {1000 * min(ps_):.1f}–{1000 * max(ps_):.1f} mm, "
              f"MCL {1000 * min(mcl_):.1f}–{1000 * max(mcl_):.1f} mm")
    bmis, depths = [r[1] for r in rows], [r[2] for r in rows]
    print(f"window depth {100 * min(depths):.1f}–{100 * max(depths):.1f} cm over BMI {min(bmis):.1f}–{max(bmis):.1f}")
