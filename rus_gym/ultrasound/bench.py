"""Benchmarks of the B-mode simulator (``python -m rus_gym.bench --only ultrasound``).

* ``ultrasound.frames_per_s`` — phased probe, 128 scanlines × 256 samples, scan conversion to 128 × 128, on
  the cardiac window of virtual subject 0 (or the rib phantom if anatomy cannot be built), one thread.
* ``ultrasound.vs_pymust_ratio`` — seconds per frame of this simulator and of ``pymust.simus`` (plane wave,
  delay-and-sum, the MUST reference) on the same small 2-D cyst phantom, their ratio, and both images'
  cyst CNR and speckle statistics (mean/std of the envelope in the background; Rayleigh: 1.91).
* ``ultrasound.rss_mb`` — resident memory of a process holding a cardiac subject and its simulator.
* ``ultrasound.subregion_means_us`` — Tang's Eq. 14 sub-region means on a 128 × 128 frame.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import subprocess
import sys
import time

import numpy as np

from rus_gym.anatomy.tissues import TissueTable, tissue_table
from rus_gym.bench import Reference, Result, median_time, register
from rus_gym.ultrasound import phantoms
from rus_gym.ultrasound.metrics import ObservationRegion, cnr
from rus_gym.ultrasound.probes import linear_probe, phased_probe
from rus_gym.ultrasound.simulator import Simulator, coupling_from_gaps, element_gaps

CYST_RADIUS = 1.5e-3
CYST_DEPTH = 2e-2
HALF_BOX = 3.5e-3
"""Half side of pymust's square scatterer region around the cyst (m)."""


def _cardiac_setup() -> tuple[Simulator, np.ndarray, np.ndarray, str]:
    probe = phased_probe(out_size=128)
    try:
        from rus_gym.anatomy.subject import make_subject
        from rus_gym.geometry import transform_from_pose6
        from rus_gym.ultrasound.__main__ import default_pose_mm_deg

        s = make_subject(0)
        pose = default_pose_mm_deg(s, "cardiac")
        T = transform_from_pose6(np.concatenate([pose[:3] / 1e3, np.deg2rad(pose[3:])]))
        T[2, 3] -= 1e-3
        sim = Simulator(s.volumes_for("cardiac"), probe, seed=0)
        c = coupling_from_gaps(element_gaps(s.heightmap, T, probe))
        return sim, T, c, "subject 0, cardiac window"
    except Exception as exc:  # anatomy unavailable: the phantom still measures the simulator
        sim = Simulator(phantoms.rib_phantom(), probe, seed=0)
        return sim, phantoms.looking_down(), np.ones(probe.n_lines), f"rib phantom ({type(exc).__name__})"


@register("ultrasound.frames_per_s", unit="1/s")
def frames_per_s() -> Result:
    """Frames per second, phased 128 lines × 256 samples → 128², one core."""
    _limit_threads()
    sim, T, c, what = _cardiac_setup()
    sim.render(T, coupling=c)
    dt = median_time(lambda: sim.render(T, coupling=c, force=2.5), warmup=20, repeat=9, number=50)
    # CPU time of this process per frame: less sensitive than wall time to other jobs on a shared machine.
    cpu = []
    for _ in range(9):
        t0 = time.process_time()
        for _ in range(50):
            sim.render(T, coupling=c, force=2.5)
        cpu.append((time.process_time() - t0) / 50)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return Result(
        1.0 / dt,
        extra={
            "ms_per_frame": dt * 1e3,
            "cpu_ms_per_frame": float(np.median(cpu)) * 1e3,
            "load_avg_1min": load,
            "scene": what,
            "coupled_lines": float(c.sum()),
        },
    )


def _limit_threads() -> None:
    try:
        import numba

        numba.set_num_threads(1)
    except Exception:  # pragma: no cover - numba without threading layer
        pass
    import cv2

    cv2.setNumThreads(1)


def _speckle_and_cnr(
    img: np.ndarray, env: np.ndarray, xs: np.ndarray, zs: np.ndarray, box: np.ndarray | None = None
) -> dict[str, float]:
    """Cyst CNR on the log image and envelope mean/std in the background ring, on a grid (x, z)."""
    d = np.hypot(xs, zs - CYST_DEPTH)
    inside = d < 0.7 * CYST_RADIUS
    ring = (d > 1.5 * CYST_RADIUS) & (d < 2.2 * CYST_RADIUS)
    if box is not None:
        ring &= box
    e = env[ring]
    return {"cnr": cnr(img, inside, ring), "speckle_mean_over_std": float(e.mean() / e.std())}


def _uniform_scatterer_table() -> TissueTable:
    """The shared table with liver made a dense, constant-amplitude scatterer (μ0 = 0, σ = 0), i.e. the
    uniform random scatterers of the pymust phantom."""
    rows = [
        dataclasses.replace(t, scatter_mu0=0.0, scatter_sigma=0.0) if t.name == "liver" else t
        for t in tissue_table().tissues.values()
    ]
    return TissueTable(rows)


def _ours_cyst() -> tuple[float, dict[str, float]]:
    probe = linear_probe(
        f0=pymust_fc(),
        depth=0.03,
        n_lines=128,
        n_samples=256,
        width=0.0254,
        aperture=0.0127,
        focus=CYST_DEPTH,
        tgc=0.0,
        gain=0.0,
        out_size=128,
    )
    vol = phantoms.cyst_phantom(
        radius=CYST_RADIUS,
        cyst_depth=CYST_DEPTH,
        background="liver",
        width=0.04,
        depth=0.04,
        length=0.004,
        spacing=1e-4,
    )
    sim = Simulator(vol, probe, tissues=_uniform_scatterer_table(), seed=0)
    T = phantoms.looking_down()
    dt = median_time(lambda: sim.render(T), warmup=3, repeat=7, number=20)
    f = sim.render(T, with_envelope=True)
    assert f.envelope is not None
    xs = np.repeat(probe.line_positions[:, None], probe.n_samples, axis=1)
    zs = np.broadcast_to(probe.ranges, xs.shape)
    box = (np.abs(xs) < HALF_BOX) & (np.abs(zs - CYST_DEPTH) < HALF_BOX)
    stats = _speckle_and_cnr(f.beam.astype(float), f.envelope.astype(float), xs, zs, box)
    return dt, stats


def pymust_fc() -> float:
    """Centre frequency of pymust's L11-5v (7.6 MHz), used by both simulators."""
    return 7.6e6


def _pymust_cyst(rng: np.random.Generator) -> tuple[float, dict[str, float], int]:
    import pymust

    param = pymust.getparam("L11-5v")
    param.fs = 4 * param.fc
    # Small phantom (a 7 mm square around the cyst, ~100 scatterers/mm², many per resolution cell) so that
    # one plane-wave frame takes about ten seconds rather than the minute of a 20,000-scatterer frame.
    n = PYMUST_SCATTERERS
    xs = rng.uniform(-HALF_BOX, HALF_BOX, n)
    zs = rng.uniform(CYST_DEPTH - HALF_BOX, CYST_DEPTH + HALF_BOX, n)
    rc = rng.standard_normal(n)
    rc[np.hypot(xs, zs - CYST_DEPTH) < CYST_RADIUS] = 0.0
    dels = pymust.txdelay(param, 0.0)
    xi, zi = np.meshgrid(
        np.linspace(-0.008, 0.008, 96), np.linspace(CYST_DEPTH - 0.007, CYST_DEPTH + 0.007, 96)
    )

    def run() -> np.ndarray:
        rf, _ = pymust.simus(xs, zs, rc, dels, param)
        iq = pymust.rf2iq(rf, param)
        m = pymust.dasmtx(1j * np.array(iq.shape), xi, zi, dels, param)
        return np.asarray(m @ iq.flatten(order="F")).reshape(xi.shape, order="F")

    t0 = time.perf_counter()
    iqb = run()
    dt = time.perf_counter() - t0
    env = np.abs(iqb)
    img = pymust.bmode(iqb, 40).astype(float)
    return dt, _speckle_and_cnr(img, env, xi, zi), n


PYMUST_SCATTERERS = 5000


@register("ultrasound.vs_pymust_ratio", unit="1/s")
def vs_pymust_ratio() -> Result:
    """Our frames/s on a small 2-D cyst phantom, pymust.simus's as the reference (ratio = speed-up), with both
    images' CNR and speckle statistics."""
    _limit_threads()
    ours_dt, ours = _ours_cyst()
    extra: dict[str, float | str] = {
        "ours_s_per_frame": ours_dt,
        "ours_cyst_cnr": ours["cnr"],
        "ours_speckle_mean_over_std": ours["speckle_mean_over_std"],
    }
    try:
        ref_dt, ref, n = _pymust_cyst(np.random.default_rng(0))
    except ImportError:
        extra["pymust"] = "not installed (pip install pymust, or make bench): no reference, no ratio"
        return Result(1.0 / ours_dt, extra=extra)
    extra.update(
        {
            "pymust_s_per_frame": ref_dt,
            "pymust_scatterers": float(n),
            "pymust_cyst_cnr": ref["cnr"],
            "pymust_speckle_mean_over_std": ref["speckle_mean_over_std"],
            # simus costs O(scatterers × elements × frequencies): the 20,000-scatterer frame, scaled.
            "pymust_s_per_frame_20k_scatterers_linear_extrapolation": ref_dt * 20000 / n,
        }
    )
    # Value and reference are both frames per second on the same phantom: ratio = value / reference = speed-up.
    return Result(1.0 / ours_dt, reference=Reference("pymust.simus", 1.0 / ref_dt, "1/s"), extra=extra)


_RSS_SCRIPT = """
import numpy as np
from rus_gym.ultrasound.bench import _cardiac_setup
sim, T, c, what = _cardiac_setup()
sim.render(T, coupling=c)
st = dict(l.split(":", 1) for l in open("/proc/self/status") if l.startswith(("VmRSS", "VmHWM")))
mb = [int(st[k].split()[0]) / 1024 for k in ("VmRSS", "VmHWM")]
print(mb[0], mb[1], sim.memory_bytes() / 2**20, what)
"""


@register("ultrasound.rss_mb", unit="MB")
def rss_mb() -> Result:
    """Resident memory (MB) of a fresh process holding a cardiac subject and its simulator (textures too)."""
    try:
        out = subprocess.run(
            [sys.executable, "-c", _RSS_SCRIPT], capture_output=True, text=True, check=True, timeout=900
        ).stdout.split(maxsplit=3)
        rss, peak, sim_mb, what = float(out[0]), float(out[1]), float(out[2]), out[3].strip()
    except (subprocess.SubprocessError, OSError, IndexError, ValueError) as exc:
        sim, T, c, what = _cardiac_setup()
        sim.render(T, coupling=c)
        rss, peak, sim_mb = _current_rss_mb(), float("nan"), sim.memory_bytes() / 2**20
        what = f"{what} (in-process: {type(exc).__name__})"
    return Result(rss, extra={"peak_rss_mb": peak, "simulator_mb": sim_mb, "scene": what})


def _current_rss_mb() -> float:
    try:
        with open(f"/proc/{os.getpid()}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@register("ultrasound.subregion_means_us", unit="us")
def subregion_means_us() -> float:
    """Tang Eq. 14 sub-region means (m = 24) on a 128 × 128 frame, microseconds."""
    p = phased_probe(out_size=128)
    omega = ObservationRegion.for_probe(p, r_min=0.03, r_max=0.12, m=24)
    img = np.random.default_rng(0).integers(0, 256, (128, 128)).astype(np.uint8)
    return median_time(lambda: omega.means(img), warmup=10, repeat=9, number=200) * 1e6
