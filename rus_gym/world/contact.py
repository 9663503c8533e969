"""The probe–skin contact of the scene: skin-plane proxies, their calibration, and respiration.

Tissue contact (why it is built this way). Soft tissue under a probe behaves like a Winkler foundation: the
pressure is proportional to the local indentation, ``p = k_w δ``, so a face pressed into the skin by a mean
indentation δ̄ feels ``F = k_w A δ̄ = K δ̄``. MuJoCo's heightfield collision, in contrast, produces one
contact per overlapped heightfield prism — up to 50 for a 38 mm face — whose number jumps as the probe slides,
which makes the force ripple and the step slow. The scene therefore keeps the heightfield for sight
(rendering, depth rays) and lets each *contact segment* of the probe face (see :mod:`rus_gym.world.probes`)
touch its own *skin-plane proxy*: a mocap plane placed, once per control period, as the least-squares plane
through the skin under that segment (5 × 2 samples). A flat segment against a plane gives its four face
corners as contacts; with per-corner stiffness ``K_seg/4`` the sum of the corner depths is the Winkler
integral of the planar indentation field, and because the fitted plane passes through the mean skin height
under the face, the force is ``K_seg`` times the mean true indentation even on curved skin. The convex face
touches the tangent plane under its centre with the lowest line of its arc.

Calibration: MuJoCo's soft constraint in direct mode (``solref = (−k, −b)``, constant impedance ``d``) reaches
the static force ``f = k r / ((1 − d) Ã)`` at penetration ``r``, with ``Ã`` the constraint's approximate
inverse inertia (``body_invweight0`` of the probe; the mocap plane adds 0). :func:`build_scene` solves this
for ``k`` so that the *whole face* has the normal stiffness ``tissue_stiffness`` (default 1.5 N/mm, documented
range 0.5–3 N/mm: indentation stiffness of abdominal and thoracic soft tissue under a probe-sized indenter),
and ``b`` for the tissue damping ratio. ``tests/world/test_world_contact.py`` measures it. The contact is
frictionless (condim 1): ultrasound gel lubricates the skin (µ ≈ 0.01–0.05).

Respiration scales the skin height ``h(x, y, t) = h₀ + (h₀ − h_min)·a(t)/(max h₀ − h_min)`` with ``a(t) = A (1
− cos 2π f t)/2``: the chest and belly rise by up to ``A`` (default 5 mm at 0.25 Hz, quiet breathing) and the
flanks much less. The heightfield's elevation and the proxies follow it.
"""

from __future__ import annotations

from typing import Final

import mujoco
import numba
import numpy as np
from numpy.typing import NDArray

from rus_gym.world.probes import ProbeShape
from rus_gym.world.surface import SurfaceArgs, skin_sample

__all__ = ["CONTACT_MARGIN", "IMPEDANCE", "calibrate_tissue", "place_proxies", "respiration_offset",
           "respiration_scale"]

FloatArray = NDArray[np.float64]

IMPEDANCE: Final = 0.05
"""Constant solimp ``d`` of the tissue contact (small: see :func:`calibrate_tissue`)."""


CONTACT_MARGIN: Final = 0.001
"""A face segment whose every face point is more than this (m) above the skin under it is clear of the skin:
its proxy is parked 1 m below (see :func:`place_proxies`)."""


def respiration_offset(amplitude: float, rate: float, t: float) -> float:
    """Peak skin rise ``a(t) = A (1 − cos 2πft)/2`` in metres at time ``t``."""
    return amplitude * 0.5 * (1.0 - np.cos(2 * np.pi * rate * t))


def respiration_scale(offset: float, zmin: float, zmax: float) -> float:
    """The factor ``1 + a(t)/(max h₀ − h_min)`` of the skin height above its minimum (1 at exhalation)."""
    span = zmax - zmin
    return 1.0 + (offset / span if span > 1e-9 else 0.0)


@numba.njit(cache=True)
def place_proxies(
    xpos: FloatArray,
    xmat: FloatArray,
    centres: FloatArray,
    samples: FloatArray,
    face: FloatArray,
    T_bw: FloatArray,
    T_wb: FloatArray,
    surf: SurfaceArgs,
    scale: float,
    out_pos: FloatArray,
    out_quat: FloatArray,
) -> None:
    """Proxy plane poses (MuJoCo quaternions w, x, y, z) under each face segment (see ``_update_surface``).

    Flat segments (``samples`` holds m ≥ 3 probe-frame points on the segment's face): the least-squares plane
    ``h = a + b x + c y`` through the skin heights under those points (body frame). The fitted plane passes
    through the mean skin height, so a flat face pressed into it is indented by exactly the mean of the true
    indentations over the face — the Winkler integral on the curved skin. Convex face (m < 3): the tangent
    plane under the segment centre, where its arc touches.

    A segment none of whose ``face`` points (probe frame, K×n×3: its face, the arc for the convex probe) lies
    inside the skin — below the skin height at its x, y, with :data:`CONTACT_MARGIN` — cannot touch it and gets
    a flat proxy 1 m below instead. The plane is unbounded, and the heightmap is a 2.5-D surface: over a cliff in
    it (the gap between trunk and arm, the couch edge) the fitted plane stands almost vertical and cut a probe
    that hovered 20-100 mm above every skin point under its face (lifts across the gap met 16-57 N that way).
    """
    for k in range(centres.shape[0]):
        # segment centre in body coordinates
        c = np.empty(3)
        for r in range(3):
            c[r] = (
                xpos[r]
                + xmat[3 * r] * centres[k, 0]
                + xmat[3 * r + 1] * centres[k, 1]
                + xmat[3 * r + 2] * centres[k, 2]
            )
        cx = T_bw[0, 0] * c[0] + T_bw[0, 1] * c[1] + T_bw[0, 2] * c[2] + T_bw[0, 3]
        cy = T_bw[1, 0] * c[0] + T_bw[1, 1] * c[1] + T_bw[1, 2] * c[2] + T_bw[1, 3]
        h, sx, sy = skin_sample(surf, scale, cx, cy)
        m = samples.shape[1]
        touching = False
        for i in range(face.shape[1]):
            for r in range(3):
                c[r] = (xpos[r] + xmat[3 * r] * face[k, i, 0] + xmat[3 * r + 1] * face[k, i, 1]
                        + xmat[3 * r + 2] * face[k, i, 2])
            bx = T_bw[0, 0] * c[0] + T_bw[0, 1] * c[1] + T_bw[0, 2] * c[2] + T_bw[0, 3]
            by = T_bw[1, 0] * c[0] + T_bw[1, 1] * c[1] + T_bw[1, 2] * c[2] + T_bw[1, 3]
            bz = T_bw[2, 0] * c[0] + T_bw[2, 1] * c[1] + T_bw[2, 2] * c[2] + T_bw[2, 3]
            hi, _, _ = skin_sample(surf, scale, bx, by)
            if bz - hi < CONTACT_MARGIN:
                touching = True
                break
        if not touching:
            m = 0
            h, sx, sy = h - 1.0, 0.0, 0.0
        if m >= 3:
            # normal equations of the plane fit, in coordinates relative to the centre
            A = np.zeros((3, 3))
            rhs = np.zeros(3)
            for i in range(m):
                for r in range(3):
                    c[r] = (
                        xpos[r]
                        + xmat[3 * r] * samples[k, i, 0]
                        + xmat[3 * r + 1] * samples[k, i, 1]
                        + xmat[3 * r + 2] * samples[k, i, 2]
                    )
                bx = T_bw[0, 0] * c[0] + T_bw[0, 1] * c[1] + T_bw[0, 2] * c[2] + T_bw[0, 3]
                by = T_bw[1, 0] * c[0] + T_bw[1, 1] * c[1] + T_bw[1, 2] * c[2] + T_bw[1, 3]
                hi, _, _ = skin_sample(surf, scale, bx, by)
                u = bx - cx
                v = by - cy
                A[0, 0] += 1.0
                A[0, 1] += u
                A[0, 2] += v
                A[1, 1] += u * u
                A[1, 2] += u * v
                A[2, 2] += v * v
                rhs[0] += hi
                rhs[1] += u * hi
                rhs[2] += v * hi
            A[1, 0] = A[0, 1]
            A[2, 0] = A[0, 2]
            A[2, 1] = A[1, 2]
            if abs(np.linalg.det(A)) > 1e-18:
                sol = np.linalg.solve(A, rhs)
                h, sx, sy = sol[0], sol[1], sol[2]
        nb0, nb1, nb2 = -sx, -sy, 1.0
        nn = np.sqrt(nb0 * nb0 + nb1 * nb1 + 1.0)
        nb0 /= nn
        nb1 /= nn
        nb2 /= nn
        for r in range(3):
            out_pos[k, r] = T_wb[r, 0] * cx + T_wb[r, 1] * cy + T_wb[r, 2] * h + T_wb[r, 3]
        n0 = T_wb[0, 0] * nb0 + T_wb[0, 1] * nb1 + T_wb[0, 2] * nb2
        n1 = T_wb[1, 0] * nb0 + T_wb[1, 1] * nb1 + T_wb[1, 2] * nb2
        n2 = T_wb[2, 0] * nb0 + T_wb[2, 1] * nb1 + T_wb[2, 2] * nb2
        # shortest-arc quaternion taking e_z to n: (1 + n_z, −n_y, n_x, 0), normalised
        if n2 > -0.999999:
            qw, qx, qy = 1.0 + n2, -n1, n0
            qn = np.sqrt(qw * qw + qx * qx + qy * qy)
            out_quat[k, 0] = qw / qn
            out_quat[k, 1] = qx / qn
            out_quat[k, 2] = qy / qn
            out_quat[k, 3] = 0.0
        else:
            out_quat[k, 0] = 0.0
            out_quat[k, 1] = 1.0
            out_quat[k, 2] = 0.0
            out_quat[k, 3] = 0.0



def calibrate_tissue(model: mujoco.MjModel, probe: ProbeShape, k_tissue: float, zeta: float) -> None:
    """Set each tissue pair's direct-mode solref so the whole face has normal stiffness ``k_tissue``.

    Static force of one soft contact in direct mode: ``f = k r / ((1 − d) Ã)`` (``Ã`` = translational
    ``body_invweight0`` of the face's body). A flat segment in full contact has four corner contacts, so its
    per-contact stiffness is ``K_seg / 4`` with ``K_seg = k_tissue · (segment length / aperture)``; the convex
    face's cylinder touches with its two rim points, ``k_tissue / 2`` each. Damping: ``c = 2 ζ √(K m̃)`` with
    ``m̃ = 1/Ã`` the arm's apparent mass at the probe, split the same way.

    Why the impedance is small (d = 0.05): the constrained dynamics are ``a = (1 − d) a₀ + d a_ref``, so a
    constraint with d near 1 attenuates every external force by (1 − d) and behaves as if the probe were 1/(1
    − d) times heavier — with d = 0.9 a pressed probe rings at 0.4 Hz. With small d the contact force is ``f ≈
    (k r − b v)/((1 − d) Ã)``: a plain Kelvin–Voigt spring-damper, i.e. the tissue.
    """
    segs = probe.segments
    lengths = segs[:, 1] - segs[:, 0]
    n_corner = 2.0 if np.isfinite(probe.radius) else 4.0
    for i, length in enumerate(lengths):
        pid = model.pair(f"tissue_{i}").id
        b1, b2 = model.geom_bodyid[model.pair_geom1[pid]], model.geom_bodyid[model.pair_geom2[pid]]
        a_tilde = float(model.body_invweight0[b1, 0] + model.body_invweight0[b2, 0])  # the mocap plane adds 0
        share = float(length / lengths.sum()) / n_corner
        k_c = k_tissue * share
        c_c = 2.0 * zeta * np.sqrt(k_tissue / a_tilde) * share
        scale = (1.0 - IMPEDANCE) * a_tilde
        model.pair_solref[pid] = (-k_c * scale, -c_c * scale)

