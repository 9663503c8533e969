"""Numba kernels of the ray-based B-mode simulator (see :mod:`rus_gym.ultrasound.simulator` for the model).

Kept separate so the physics reads in one place and the compiled code is cached (``cache=True``).
All arrays are preallocated by the caller; nothing here allocates per frame except tiny scalars.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

LN10_OVER_10 = math.log(10.0) / 10.0
TEX_SCALE = 1.0 / 32.0
"""Texture records are int8: value = stored · TEX_SCALE for the phasor and the amplitude deviate (±3.97);
the presence value is stored as u − 128."""


@intrinsic
def _voidptr(typingctx, src):  # pragma: no cover - compile-time
    """int64 address → void* (to view the subject's label arrays in place, see :func:`march`)."""
    sig = types.voidptr(src)

    def codegen(cgctx, builder, sig, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return sig, codegen


@njit(cache=True, fastmath=True, nogil=True)
def _vidx(o, i, j, k, ny, nz):  # pragma: no cover - jit
    """Flat index of voxel (i, j, k) of a C-ordered volume starting at ``o``."""
    return o + (i * ny + j) * nz + k


@njit(cache=True, fastmath=True, nogil=True)
def _ray_volume_setup(ox, oy, oz, dx, dy, dz, vol_shape, vol_inv_sp, vol_org, n_vol, f0, df, t_in, t_out):
    """Per volume: fractional voxel index along the ray ``f(r) = f0 + df · r`` (offset by ½ so that ``int``
    rounds to the nearest voxel) and the range interval ``[t_in, t_out)`` where the ray is inside the grid
    (slab method). Replaces six comparisons per volume and sample by two.
    """  # pragma: no cover - jit
    for v in range(n_vol):
        lo = -1e30
        hi = 1e30
        for a in range(3):
            o = (ox, oy, oz)[a]
            d = (dx, dy, dz)[a]
            f = (o - vol_org[v, a]) * vol_inv_sp[v, a] + 0.5
            g = d * vol_inv_sp[v, a]
            f0[v, a] = f
            df[v, a] = g
            n = vol_shape[v, a]
            if abs(g) < 1e-12:
                if f < 0.0 or f >= n:
                    lo = 1e30
                    hi = -1e30
            else:
                a0 = (0.0 - f) / g
                a1 = (n - f) / g
                if a0 > a1:
                    a0, a1 = a1, a0
                lo = max(lo, a0)
                hi = min(hi, a1)
        t_in[v] = lo
        t_out[v] = hi


@njit(cache=True, fastmath=True, nogil=True)
def _lookup(ro, f0, df, t_in, t_out, vol_data, vol_off, vol_shape, n_vol):  # pragma: no cover - jit
    """Label at range ``ro`` of the current ray: first volume (finest first) containing it; 0 (air) outside.

    ``vol_data`` is a byte view spanning all volumes' label arrays in place; volume ``v`` (C order, shape
    ``vol_shape[v]``) starts at ``vol_off[v]``. Returns ``(label, volume index or −1, i, j, k)``.
    """
    for v in range(n_vol):
        if ro < t_in[v] or ro >= t_out[v]:
            continue
        i = min(max(int(f0[v, 0] + df[v, 0] * ro), 0), vol_shape[v, 0] - 1)
        j = min(max(int(f0[v, 1] + df[v, 1] * ro), 0), vol_shape[v, 1] - 1)
        k = min(max(int(f0[v, 2] + df[v, 2] * ro), 0), vol_shape[v, 2] - 1)
        return vol_data[_vidx(vol_off[v], i, j, k, vol_shape[v, 1], vol_shape[v, 2])], v, i, j, k
    return np.uint8(0), -1, 0, 0, 0


@njit(cache=True, fastmath=True, nogil=True)
def _ind(data, idx, lab):  # pragma: no cover - jit
    return 1.0 if data[idx] == lab else 0.0


@njit(cache=True, fastmath=True, nogil=True)
def _cos_incidence(lab, v, i, j, k, dx, dy, dz, vol_data, vol_off, vol_shape, vol_inv_sp):  # pragma: no cover
    """|cos θ| between the beam and the normal of the interface entered at voxel (i, j, k) of volume v.

    The normal is the central-difference gradient of the indicator ``label == lab`` (the region entered).
    """
    if v < 0:
        return 1.0
    ny = vol_shape[v, 1]
    nz = vol_shape[v, 2]
    o = vol_off[v]
    i0 = max(i - 1, 0)
    i1 = min(i + 1, vol_shape[v, 0] - 1)
    j0 = max(j - 1, 0)
    j1 = min(j + 1, ny - 1)
    k0 = max(k - 1, 0)
    k1 = min(k + 1, nz - 1)
    bj = vol_shape[v, 1]
    bk = vol_shape[v, 2]
    gx = _ind(vol_data, _vidx(o, i1, j, k, bj, bk), lab) - _ind(vol_data, _vidx(o, i0, j, k, bj, bk), lab)
    gy = _ind(vol_data, _vidx(o, i, j1, k, bj, bk), lab) - _ind(vol_data, _vidx(o, i, j0, k, bj, bk), lab)
    gz = _ind(vol_data, _vidx(o, i, j, k1, bj, bk), lab) - _ind(vol_data, _vidx(o, i, j, k0, bj, bk), lab)
    gx *= vol_inv_sp[v, 0]
    gy *= vol_inv_sp[v, 1]
    gz *= vol_inv_sp[v, 2]
    n = math.sqrt(gx * gx + gy * gy + gz * gz)
    if n == 0.0:
        return 1.0
    return abs(gx * dx + gy * dy + gz * dz) / n


@njit(cache=True, fastmath=True, nogil=True)
def march(
    R,
    t,
    origins,
    dirs,
    lookup_r,
    coupling,
    vol_base,
    vol_span,
    vol_off,
    vol_shape,
    vol_inv_sp,
    vol_org,
    n_vol,
    amp_step,
    imped,
    mu0_u8,
    mu1,
    sigma,
    tex_off,
    tex,
    tex_inv,
    tex_mask,
    tex_bb,
    z_couplant,
    spec_gain,
    spec_exp,
    vis_e2,
    vis_thr,
    vis_rx,
    shadow_step,
    shadow_thr,
    reverb,
    reverb_face,
    fascia,
    z_fascia,
    amp_floor,
    out_re,
    out_im,
    out_lab,
    out_vis,
):  # pragma: no cover - jit
    """Ray march of every scanline through the label volumes (Bürger et al. 2013 model).

    Sample ``s`` of line ``l`` looks up the body point ``o_l + d_l · lookup_r[s]`` (``lookup_r`` is the range,
    minus the near-field compression shift). The two-way *amplitude* ``a = sqrt(I)`` is tracked: per step it
    is multiplied by ``amp_step[label] = exp(−α₂ dr / 2)`` (two-way intensity ``10^(−2 α f d / 10)``); at a
    label change the specular echo ``spec_gain · a · sqrt(R) · |cos θ|^spec_exp`` is emitted with
    ``R = ((Z₂ cos θ − Z₁)/(Z₂ cos θ + Z₁))²`` and ``a`` continues with the two-way transmission ``(1 − R)``;
    diffuse scattering adds ``a · [u > μ0] · max(μ1 + σ n, 0) · (re + i im)`` from the texture record
    ``(re, im, n, u)`` of texel (i, j, k), stored flat in 8³-texel bricks (int8; see ``TEX_SCALE``);
    ``tex_bb`` = log2(bricks per axis).
    Leading air between the face and
    the skin is the couplant (gel, impedance ``z_couplant``); ``coupling[l]`` is the line's two-way intensity
    factor, of which the transmit half (amplitude ``coupling^¼``) is applied here and the receive half in
    :func:`psf_log`.

    Visibility (``out_vis``): a sample is visible where (a) its expected echo power
    ``a² · vis_rx[l] · vis_e2[label]`` (``vis_e2`` the tissue's mean scattered power, ``vis_rx`` the receive
    half of the coupling) is at least ``vis_thr[s]`` (the floor — receiver noise or the bottom of the displayed
    dynamic range after gain and TGC — plus a margin, converted back to the echo's level before gain), and
    (b) the *shadow amplitude* ``sh`` — the product of the interfaces' transmissions ``(1 − R)`` and of the
    attenuation inside shadowing tissues (``shadow_step[label]``, 1 for ordinary soft tissue) — is at least
    ``shadow_thr``: normal attenuation does not shadow, bone and gas do.

    Reverberation (A-lines): where the ray enters a ``reverb`` tissue (gas-filled lung) from tissue, the
    pleural echo ``E₁`` at sample ``s_p`` bounces between the pleura and the probe face; the ``k``-th copy
    arrives at range ``k · r_p`` (sample ``k (s_p + ½) − ½``) with amplitude ``E₁ qᵏ⁻¹``,
    ``q = reverb_face · sqrt(R) · |cos θ|^p · a_p`` (``a_p`` the two-way amplitude transmission face → pleura,
    ``reverb_face`` the amplitude reflection of the probe face; Lichtenstein 2014, "A-lines").

    Fascia: where the ray passes from one skeletal muscle into another (``fascia`` true for both labels), the
    epimysium between them — dense connective tissue of impedance ``z_fascia``, thicker than the wavelength — is
    two interfaces, muscle → fascia → muscle, whose reflections add (incoherently): the bright septa that outline
    each muscle in a musculoskeletal scan, as strong as the beam meets them head-on.

    Once the amplitude is below ``amp_floor`` (a tenth of the receiver noise over the largest possible echo)
    the line is shadowed for good and only labels are looked up.
    """
    n_lines = origins.shape[0]
    n_samp = lookup_r.shape[0]
    # The subject's label arrays are read in place: one byte view from the lowest of their addresses
    # (``vol_base``) over ``vol_span`` bytes; only the volumes' own ranges are ever indexed.
    vol_data = numba.carray(_voidptr(vol_base), (vol_span,), np.uint8)  # type: ignore[call-arg]
    f0 = np.empty((n_vol, 3))
    df = np.empty((n_vol, 3))
    t_in = np.empty(n_vol)
    t_out = np.empty(n_vol)
    for l in range(n_lines):
        ox = R[0, 0] * origins[l, 0] + R[0, 1] * origins[l, 1] + R[0, 2] * origins[l, 2] + t[0]
        oy = R[1, 0] * origins[l, 0] + R[1, 1] * origins[l, 1] + R[1, 2] * origins[l, 2] + t[1]
        oz = R[2, 0] * origins[l, 0] + R[2, 1] * origins[l, 1] + R[2, 2] * origins[l, 2] + t[2]
        dx = R[0, 0] * dirs[l, 0] + R[0, 1] * dirs[l, 1] + R[0, 2] * dirs[l, 2]
        dy = R[1, 0] * dirs[l, 0] + R[1, 1] * dirs[l, 1] + R[1, 2] * dirs[l, 2]
        dz = R[2, 0] * dirs[l, 0] + R[2, 1] * dirs[l, 1] + R[2, 2] * dirs[l, 2]
        _ray_volume_setup(ox, oy, oz, dx, dy, dz, vol_shape, vol_inv_sp, vol_org, n_vol, f0, df, t_in, t_out)
        amp = coupling[l] ** 0.25  # transmit half of the two-way intensity factor
        amp0 = amp
        rx2 = vis_rx[l]
        sh = 1.0
        l_sh = 1.0
        l_e2 = vis_e2[0]
        pl_s = -1  # sample of the first entry into a reverberating tissue (the pleura), −1 = none yet
        pl_amp = 0.0
        pl_q = 0.0
        prev_z = z_couplant
        prev_lab = -1
        leading = True
        # The finest volume's ray parameters in registers: most samples are found there (the same arithmetic
        # as in :func:`_lookup`, which serves the rest).
        fa, fb, fc = f0[0, 0], f0[0, 1], f0[0, 2]
        ga, gb, gc = df[0, 0], df[0, 1], df[0, 2]
        lo0, hi0 = t_in[0], t_out[0]
        na, nb, nc = vol_shape[0, 0] - 1, vol_shape[0, 1] - 1, vol_shape[0, 2] - 1
        off0, sb, sc = vol_off[0], vol_shape[0, 1], vol_shape[0, 2]
        # and the next finer one's (a subject's 1 mm torso volume around the 0.5 mm organ volume: 44 % of a
        # cardiac frame's samples; an empty range when there is no second volume)
        if n_vol > 1:
            fa1, fb1, fc1 = f0[1, 0], f0[1, 1], f0[1, 2]
            ga1, gb1, gc1 = df[1, 0], df[1, 1], df[1, 2]
            lo1, hi1 = t_in[1], t_out[1]
            na1, nb1, nc1 = vol_shape[1, 0] - 1, vol_shape[1, 1] - 1, vol_shape[1, 2] - 1
            off1, sb1, sc1 = vol_off[1], vol_shape[1, 1], vol_shape[1, 2]
        else:
            fa1 = fb1 = fc1 = ga1 = gb1 = gc1 = 0.0
            lo1, hi1 = 1e30, -1e30
            na1 = nb1 = nc1 = off1 = sb1 = sc1 = 0
        # The current label's tissue parameters (refreshed where the label changes).
        l_step = 1.0
        l_mu1 = 0.0
        l_sigma = 0.0
        l_scat = False
        l_mu0 = 0.0
        l_ti = np.int64(0)
        l_tj = np.int64(0)
        l_tk = np.int64(0)
        for s in range(n_samp):
            ro = lookup_r[s]
            px = ox + dx * ro
            py = oy + dy * ro
            pz = oz + dz * ro
            if ro >= lo0 and ro < hi0:
                i = min(max(int(fa + ga * ro), 0), na)
                j = min(max(int(fb + gb * ro), 0), nb)
                k = min(max(int(fc + gc * ro), 0), nc)
                lab = vol_data[_vidx(off0, i, j, k, sb, sc)]
                v = 0
            elif ro >= lo1 and ro < hi1:
                i = min(max(int(fa1 + ga1 * ro), 0), na1)
                j = min(max(int(fb1 + gb1 * ro), 0), nb1)
                k = min(max(int(fc1 + gc1 * ro), 0), nc1)
                lab = vol_data[_vidx(off1, i, j, k, sb1, sc1)]
                v = 1
            else:
                lab, v, i, j, k = _lookup(ro, f0, df, t_in, t_out, vol_data, vol_off, vol_shape, n_vol)
            out_lab[l, s] = lab
            if leading and lab == 0:
                out_re[l, s] = 0.0
                out_im[l, s] = 0.0
                out_vis[l, s] = 1 if amp * amp * rx2 * l_e2 >= vis_thr[s] else 0
                continue
            leading = False
            re = 0.0
            im = 0.0
            if amp < amp_floor:
                # Shadowed below the receiver-noise floor: no visible echo comes back; only labels are needed.
                out_re[l, s] = 0.0
                out_im[l, s] = 0.0
                out_vis[l, s] = 0
                continue
            if lab != prev_lab:
                z2 = imped[lab]
                if prev_lab >= 0 or prev_z != z2:
                    c = _cos_incidence(lab, v, i, j, k, dx, dy, dz, vol_data, vol_off, vol_shape, vol_inv_sp)
                    num = z2 * c - prev_z
                    den = z2 * c + prev_z
                    refl = (num / den) ** 2 if den > 0 else 1.0
                    if prev_lab > 0 and fascia[lab] and fascia[prev_lab]:
                        n1 = z_fascia * c - prev_z
                        d1 = z_fascia * c + prev_z
                        n2 = z2 * c - z_fascia
                        d2 = z2 * c + z_fascia
                        refl = (n1 / d1) ** 2 + (n2 / d2) ** 2 if d1 > 0 and d2 > 0 else refl
                    if refl > 1.0:
                        refl = 1.0
                    rc = math.sqrt(refl) * c**spec_exp
                    re += spec_gain * amp * rc
                    if pl_s < 0 and reverb[lab] and prev_lab > 0 and not reverb[prev_lab]:
                        pl_s = s
                        pl_amp = spec_gain * amp * rc
                        pl_q = reverb_face * rc * amp / amp0 if amp0 > 0.0 else 0.0
                    amp *= 1.0 - refl
                    sh *= 1.0 - refl
                prev_lab = lab
                prev_z = z2
                l_step = amp_step[lab]
                l_mu1 = mu1[lab]
                l_sigma = sigma[lab]
                l_scat = l_mu1 != 0.0 or l_sigma != 0.0
                l_mu0 = mu0_u8[lab]
                l_ti = tex_off[lab, 0]
                l_tj = tex_off[lab, 1]
                l_tk = tex_off[lab, 2]
                l_sh = shadow_step[lab]
                l_e2 = vis_e2[lab]
            amp *= l_step
            sh *= l_sh
            # Diffuse scattering from the texture fixed in the body frame.
            if l_scat:
                ti = (math.floor(px * tex_inv) + l_ti) & tex_mask
                tj = (math.floor(py * tex_inv) + l_tj) & tex_mask
                tk = (math.floor(pz * tex_inv) + l_tk) & tex_mask
                # Bricked layout (8³ texels per brick, 4 int8 per texel) in one flat array.
                q = (((((ti >> 3) << tex_bb) | (tj >> 3)) << tex_bb | (tk >> 3)) << 11) | (
                    ((ti & 7) << 8) | ((tj & 7) << 5) | ((tk & 7) << 2)
                )
                # Branch-free: presence is a coin flip per texel; a branch would mispredict half the time.
                present = 1.0 if tex[q + 3] > l_mu0 else 0.0
                g = max(l_mu1 + l_sigma * TEX_SCALE * tex[q + 2], 0.0) * present
                a = g * amp * TEX_SCALE
                re += a * tex[q]
                im += a * tex[q + 1]
            out_re[l, s] = re
            out_im[l, s] = im
            out_vis[l, s] = 1 if (amp * amp * rx2 * l_e2 >= vis_thr[s] and sh >= shadow_thr) else 0
        if pl_s >= 0:
            # A-lines: copies of the pleural echo at integer multiples of its range, each q times the last.
            a = pl_amp
            k = 2
            while True:
                a *= pl_q
                sk = int(k * (pl_s + 0.5))  # round(k (s_p + ½) − ½)
                if sk >= n_samp or a < amp_floor:
                    break
                out_re[l, sk] += a
                k += 1


@njit(cache=True, fastmath=True, nogil=True)
def psf_log(
    in_re,
    in_im,
    h_ax,
    h_lat_t,
    tap_lo,
    tap_hi,
    coupling,
    noise_re,
    noise_im,
    noise_off,
    noise_level,
    gain_db,
    dyn_db,
    h_aa,
    tmp_re,
    tmp_im,
    acc_re,
    acc_im,
    out_u8,
    out_env,
    want_env,
):  # pragma: no cover - jit
    """PSF convolution in the analytic (IQ) domain, envelope, TGC and log compression.

    Axial: the complex envelope of the Gaussian-modulated cosine pulse is its Gaussian envelope (the carrier
    phase is carried by each scatterer's random phase), ``h_ax`` (unit energy). Lateral: Gaussian across
    lines whose width follows the beam at each range, ``h_lat_t[K + k, s]`` (unit energy over k at each s),
    zero outside ``tap_lo[K + k] <= s < tap_hi[K + k]`` (wide taps matter in the near field only).
    Then the receive coupling of the line, receiver noise, ``env = |·|``; the echo power is averaged over the
    output pixel's extent in range with the taps ``h_aa`` (anti-aliasing before scan conversion: a pixel
    shows the mean power of the samples it covers instead of one point of the speckle; the taps are not
    normalised at the line's ends, ``gain_db`` carries the correction), ``dB = 10 log10 P̄ + gain_db[s]``,
    grey ``= 255 (dB + DR)/DR``. ``out_env`` is the envelope before the averaging.
    ``noise_off + n_lines · n_samples`` must not exceed the noise buffer length. The loops run over whole
    contiguous rows so that LLVM vectorises them.
    """
    n_lines, n_samp = in_re.shape
    ka = (h_ax.shape[0] - 1) // 2
    kl = (h_lat_t.shape[0] - 1) // 2
    na = (h_aa.shape[0] - 1) // 2
    for l in range(n_lines):
        tr = tmp_re[l]
        ti = tmp_im[l]
        xr = in_re[l]
        xi = in_im[l]
        tr[:] = 0.0
        ti[:] = 0.0
        for k in range(-ka, ka + 1):
            w = np.float32(h_ax[k + ka])
            lo = max(0, -k)
            hi = min(n_samp, n_samp - k)
            tr_ = tr[lo:hi]
            ti_ = ti[lo:hi]
            xr_ = xr[lo + k : hi + k]
            xi_ = xi[lo + k : hi + k]
            for s in range(hi - lo):
                tr_[s] += w * xr_[s]
                ti_[s] += w * xi_[s]
    inv_dyn = np.float32(255.0 / dyn_db)
    # 10 log10(p) = 10 log10(2) · log2(p): the envelope power is log-compressed without a square root.
    c10l2 = np.float32(10.0 * math.log10(2.0))
    nl = np.float32(noise_level)
    dyn32 = np.float32(dyn_db)
    for l in range(n_lines):
        acc_re[:] = 0.0
        acc_im[:] = 0.0
        lo = max(l - kl, 0)
        hi = min(l + kl, n_lines - 1)
        for q in range(lo, hi + 1):
            kk = q - l + kl
            w = h_lat_t[kk]
            tr = tmp_re[q]
            ti = tmp_im[q]
            s0 = tap_lo[kk]
            s1 = tap_hi[kk]
            # Slices with a zero base let LLVM prove unit strides and vectorise (3× faster than indexing).
            ar_ = acc_re[s0:s1]
            ai_ = acc_im[s0:s1]
            w_ = w[s0:s1]
            tr_ = tr[s0:s1]
            ti_ = ti[s0:s1]
            for s in range(s1 - s0):
                ar_[s] += w_[s] * tr_[s]
                ai_[s] += w_[s] * ti_[s]
        base = noise_off + l * n_samp
        rx = np.float32(coupling[l] ** 0.25)  # receive half of the line's coupling
        for s in range(n_samp):
            ar = rx * acc_re[s] + nl * noise_re[base + s]
            ai = rx * acc_im[s] + nl * noise_im[base + s]
            acc_re[s] = ar * ar + ai * ai
        if want_env:
            for s in range(n_samp):
                out_env[l, s] = math.sqrt(acc_re[s])
        if na > 0:
            acc_im[:] = 0.0
            for k in range(-na, na + 1):
                w = h_aa[k + na]
                lo = max(0, -k)
                hi = min(n_samp, n_samp - k)
                ai_ = acc_im[lo:hi]
                ar_ = acc_re[lo + k : hi + k]
                for s in range(hi - lo):
                    ai_[s] += w * ar_[s]
            pw = acc_im
        else:
            pw = acc_re
        # Fast log2 from the IEEE-754 bits (vectorises; |error| < 2e-4 in log2, < 1e-3 dB).
        bits = pw.view(np.int32)
        for s in range(n_samp):
            b = max(bits[s], np.int32(1))
            e = np.float32((b >> 23) - 127)
            f = np.float32(b & 0x7FFFFF) * np.float32(1.0 / 8388608.0)
            lg2 = e + f * (
                np.float32(1.4385477)
                + f * (np.float32(-0.6780875) + f * (np.float32(0.3236423) - f * np.float32(0.0842923)))
            )
            g = (c10l2 * lg2 + gain_db[s] + dyn32) * inv_dyn
            g = min(max(g, np.float32(0.0)), np.float32(255.0))
            out_u8[l, s] = np.uint8(g + np.float32(0.5)) if g < np.float32(254.5) else np.uint8(255)



@njit(cache=True, nogil=True)
def scan_convert(beam, labvis, lin_idx, lin_w, nn_idx, nn_keep, out_u8, out_lv):  # pragma: no cover - jit
    """Both scan conversions of a frame in one pass over flat arrays, with the tables of
    :func:`rus_gym.ultrasound.simulator.scan_conversion_tables` (bit-identical to ``cv2.remap``):

    * ``out_u8[p] = (Σ_k lin_w[p, k] · beam[lin_idx[p, k]] + 2¹⁴) >> 15`` — OpenCV's fixed-point bilinear
      interpolation of the uint8 beam image (weights summing to 2¹⁵, 0 for neighbours outside the image);
    * ``out_lv[p] = labvis[nn_idx[p]] · nn_keep[p]`` — nearest neighbour of the label/visibility pairs (one
      uint16 each), 0 outside.
    """
    for p in range(out_u8.shape[0]):
        acc = np.int32(1 << 14)
        for k in range(4):
            acc += lin_w[p, k] * np.int32(beam[lin_idx[p, k]])
        out_u8[p] = np.uint8(acc >> 15)
        out_lv[p] = labvis[nn_idx[p]] * nn_keep[p]
