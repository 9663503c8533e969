"""Pictures of a subject for people: label slices through the heart, liver and kidneys, and the surface.

``python -m rus_gym.anatomy show ID --out fig.png`` (or a phantom name instead of the id) draws them
with matplotlib's Agg backend. Slices are sampled with :meth:`Subject.label_at` on a 1 mm grid, so
they show the finest volume available at every point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.subject import Subject
from rus_gym.anatomy.tissues import tissue_table

__all__ = ["label_colours", "render_subject", "slice_labels"]

_COLOURS = {
    "air": (0.0, 0.0, 0.0),
    "skin": (0.95, 0.8, 0.7),
    "fat": (1.0, 0.93, 0.55),
    "muscle": (0.8, 0.3, 0.3),
    "bone": (1.0, 1.0, 1.0),
    "cartilage": (0.6, 0.85, 0.95),
    "lung": (0.35, 0.45, 0.6),
    "myocardium": (0.7, 0.1, 0.15),
    "blood": (0.95, 0.2, 0.2),
    "pericardium": (0.9, 0.6, 0.7),
    "liver": (0.55, 0.3, 0.15),
    "kidney": (0.75, 0.45, 0.2),
    "thyroid": (0.3, 0.7, 0.4),
    "breast": (0.95, 0.75, 0.85),
    "water": (0.2, 0.4, 0.9),
    "gelatine": (0.85, 0.85, 0.75),
    "pva": (0.7, 0.5, 0.6),
    "pla": (0.95, 0.95, 0.95),
    "aorta": (1.0, 0.35, 0.1),
    "vein": (0.3, 0.3, 0.95),
    "cyst": (0.1, 0.1, 0.3),
    "lesion": (0.9, 0.9, 0.4),
    "soft_tissue": (0.7, 0.55, 0.5),
    "tendon": (0.9, 0.9, 0.8),
    "spinal_cord": (0.9, 0.9, 0.3),
    "extensor_carpi_ulnaris": (0.2, 0.6, 0.9),
    "extensor_digiti_minimi": (0.2, 0.9, 0.6),
    "extensor_digitorum": (0.9, 0.6, 0.2),
    "extensor_carpi_radialis_brevis": (0.7, 0.3, 0.9),
}


def label_colours() -> NDArray[np.float64]:
    """RGB per label (256×3); unknown labels grey."""
    tab = tissue_table()
    lut = np.full((256, 3), 0.5)
    for t in tab.tissues.values():
        lut[t.label] = _COLOURS.get(t.name, (0.5, 0.5, 0.5))
    return lut


def slice_labels(
    s: Subject, axis: int, value: float, lo: NDArray[np.float64], hi: NDArray[np.float64], step: float = 0.001
) -> tuple[NDArray[np.uint8], tuple[float, float, float, float]]:
    """Labels on the plane ``coordinate[axis] = value`` over the box lo–hi (the other two axes), and the
    matplotlib extent (in mm) of the image; rows run along the second remaining axis."""
    a, b = [k for k in range(3) if k != axis]
    ua = np.arange(lo[a], hi[a], step)
    ub = np.arange(lo[b], hi[b], step)
    P = np.zeros((len(ub), len(ua), 3))
    P[..., a] = ua[None, :]
    P[..., b] = ub[:, None]
    P[..., axis] = value
    lab = s.label_at(P)
    return lab, (lo[a] * 1e3, hi[a] * 1e3, lo[b] * 1e3, hi[b] * 1e3)


def render_subject(s: Subject, out: str | Path, dpi: int = 110) -> Path:
    """Write the picture of ``s`` to ``out`` (PNG): surface height map plus three or four label slices."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lut = label_colours()
    lo, hi = s.coarse.extent
    lm = s.landmarks
    panels: list[tuple[str, int, float]] = []
    if "heart" in lm:
        panels.append(("axial through the heart", 1, float(lm["heart"][1])))
        panels.append(("sagittal through the heart", 0, float(lm["heart"][0])))
    if "liver" in lm:
        panels.append(("axial through the liver", 1, float(lm["liver"][1])))
    if "kidney_left" in lm:
        panels.append(
            ("axial through the kidneys", 1, float(0.5 * (lm["kidney_left"][1] + lm["kidney_right"][1])))
        )
    if not panels:  # phantoms: the middle of the block along y and x
        mid = 0.5 * (lo + hi)
        panels = [
            ("cross-section (y = centre)", 1, float(mid[1])),
            ("long section (x = centre)", 0, float(mid[0])),
        ]
    n = 1 + len(panels)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 5.2), squeeze=False)
    ax = axes[0, 0]
    hm = s.heightmap
    ext = (hm.x0 * 1e3, (hm.x0 + hm.size_xy[0]) * 1e3, hm.y0 * 1e3, (hm.y0 + hm.size_xy[1]) * 1e3)
    im = ax.imshow(hm.z * 1e3, origin="lower", extent=ext, cmap="viridis")
    kp = s.keypoints
    ok = np.all(np.isfinite(kp), axis=1)
    ax.plot(kp[ok, 0] * 1e3, kp[ok, 1] * 1e3, "r.", ms=5)
    ax.set_title("skin height (mm) + keypoints")
    ax.set_xlabel("x (mm, subject's left →)")
    ax.set_ylabel("y (mm, head ↑)")
    fig.colorbar(im, ax=ax, fraction=0.046)
    for k, (title, axis, value) in enumerate(panels, start=1):
        ax = axes[0, k]
        if axis == 1:  # axial: x horizontal, z vertical, limited to the trunk width
            half = float(min(max(abs(lo[0]), abs(hi[0])), 0.25))
            box_lo = np.array([-half, 0.0, 0.0])
            box_hi = np.array([half, 0.0, hi[2]])
        else:  # sagittal: y horizontal, z vertical, around the slice landmark
            yc = float(lm["heart"][1]) if "heart" in lm else 0.5 * float(lo[1] + hi[1])
            span = float(min(0.35, 0.5 * (hi[1] - lo[1])))
            box_lo = np.array([0.0, yc - span, 0.0])
            box_hi = np.array([0.0, yc + span, hi[2]])
        lab, ext2 = slice_labels(s, axis, value, box_lo, box_hi)
        ax.imshow(lut[lab], origin="lower", extent=ext2, interpolation="nearest")
        ax.set_title(f"{title}\n({'y' if axis == 1 else 'x'} = {value * 1e3:.0f} mm)", fontsize=9)
        ax.set_xlabel("x (mm)" if axis == 1 else "y (mm)")
        ax.set_ylabel("z (mm)")
    tab = tissue_table()
    present = sorted({int(v) for v in np.unique(s.coarse.labels)} - {0})
    handles = [plt.Rectangle((0, 0), 1, 1, color=lut[v]) for v in present]
    fig.legend(
        handles, [tab.name(v) for v in present], loc="lower center", ncol=min(8, len(present)), fontsize=7
    )
    fig.suptitle(
        f"{s.name}"
        + (
            f" — {s.params.sex}, {s.params.height:.2f} m, BMI {s.params.bmi:.1f}"
            if s.params is not None
            else ""
        )
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
