"""Benchmarks of rus_gym.anatomy: ``python -m rus_gym.bench --only anatomy``.

``anatomy.store_mb_per_worker`` (issue #18): the private resident memory a built subject adds to an extra env
worker while another worker of the machine already holds it — volumes memory-mapped from the store are shared
page-cache pages, so what remains is the worker's own task (simulator textures, scene, MuJoCo data); the
reference is the same with private copies (``RUS_GYM_MMAP=0``), measured in the same run. Target ≤ 30 MB.

``anatomy.import_ct_s``: seconds to import a 512 × 512 × 400 CT (:func:`synthetic_ct`), budget ≤ 30 s.

``anatomy.build_s``: seconds to build a subject from its id with no cache — parameters, shapes, the
skin height map and mesh, the 3 mm whole-body volume and both cardiac volumes (0.5 mm near field and
1 mm deep field), i.e. what a cardiac environment needs. The issue's budget is ≤ 2 s. ``extra`` also
reports all windows, a disk-cache read and the memory of the cardiac set.
"""

from __future__ import annotations

import tempfile
import time

from rus_gym.anatomy.params import draw_params
from rus_gym.anatomy.subject import build_subject, clear_memory_cache, make_subject
from rus_gym.bench import Reference, Result, median_time, register


def _build_cardiac() -> int:
    s = build_subject(draw_params(1100), 1100, cache=False)
    vols = s.volumes_for("cardiac")
    return sum(v.labels.nbytes for v in vols)


@register("anatomy.build_s", unit="s")
def build_s() -> Result:
    """Build one subject (surface + coarse + cardiac volumes) without any cache."""
    t = median_time(_build_cardiac, warmup=1, repeat=3)
    nbytes = _build_cardiac()
    t0 = time.perf_counter()
    s = build_subject(draw_params(1101), 1101, cache=False)
    for name in s.windows:
        s.windows[name]
    t_all = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        make_subject(1102, cache=d).volumes_for("cardiac")
        clear_memory_cache()
        t0 = time.perf_counter()
        make_subject(1102, cache=d).volumes_for("cardiac")
        t_read = time.perf_counter() - t0
        clear_memory_cache()
    return Result(
        t,
        extra={
            "all_windows_s": round(t_all, 3),
            "cache_read_cardiac_s": round(t_read, 3),
            "cardiac_set_MB": round(nbytes / 1e6, 1),
        },
    )


def synthetic_ct(path: str, subject_id: int = 1100) -> str:
    """A 512 × 512 × 400 thorax–abdomen CT (0.98 × 0.98 mm in-plane, 1.5 mm slices, HU with noise and a couch)
    resampled from a virtual subject's 3 mm volume — the size of a common clinical CT."""
    import numpy as np

    from rus_gym.anatomy.ct import export_ct
    from rus_gym.anatomy.volume import LabelVolume

    v = make_subject(subject_id).coarse
    lo = np.array([-0.25, -0.55, -0.02])
    sp = np.array([0.5 / 512, 0.0015, 0.5 / 512])
    shape = (512, 400, 512)
    f = [(lo[a] + np.arange(shape[a]) * sp[a] - v.origin[a]) / v.spacing[a] for a in range(3)]
    lab = v.labels[np.ix_(*[np.clip(np.rint(x).astype(int), 0, v.shape[a] - 1) for a, x in enumerate(f)])]
    for a, x in enumerate(f):
        outside = np.nonzero((x < -0.5) | (x > v.shape[a] - 0.5))[0]
        np.moveaxis(lab, a, 0)[outside] = 0
    big = LabelVolume(labels=np.ascontiguousarray(lab), spacing=sp, origin=lo)
    return str(export_ct(big, path, seed=subject_id))


@register("anatomy.import_ct_s", unit="s")
def import_ct_s() -> Result:
    """Import a 512 × 512 × 400 CT (HU only: outline, tissues, skin, frame, landmarks); the issue's budget ≤ 30 s."""
    import warnings

    from rus_gym.anatomy.ct import import_ct

    with tempfile.TemporaryDirectory() as d:
        path = synthetic_ct(f"{d}/ct.nii.gz")
        info: dict[str, object] = {}

        def run() -> None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a partial CT: keypoints left NaN
                info.update(import_ct(path).info)

        t = median_time(run, warmup=0, repeat=2)
    sec = info["seconds"]
    assert isinstance(sec, dict)
    return Result(t, extra={k: round(float(v), 2) for k, v in sec.items() if k != "total"})


# --------------------------------------------------------------------------------------------- subject store (#18)


def prepare_store(env_id: str, ids: list[int]) -> None:
    """Build and plan ``ids`` for ``env_id`` into the disk cache and write their memory-mapped copies (in a
    fresh process, so that the caller's process holds none of them): the state of a store after
    ``python -m rus_gym.anatomy build`` and one run that loaded them."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    p = ctx.Process(target=_prepare_store, args=(env_id, ids))
    p.start()
    p.join()
    if p.exitcode != 0:
        raise RuntimeError(f"preparing the store of {env_id} subjects {ids} failed (exit code {p.exitcode})")


def _prepare_store(env_id: str, ids: list[int]) -> None:
    import gymnasium as gym

    import rus_gym  # noqa: F401
    from rus_gym.envs.check import check_subject

    for s in ids:
        row = check_subject(env_id, s, reset=False)  # builds into the cache (volumes in memory, not mapped)
        if not row.ok:
            raise RuntimeError(f"subject {s}: {row.error}")
    clear_memory_cache()
    for s in ids:  # a load from the cache writes each volume's mapped copy
        env = gym.make(env_id, subjects=[s])
        env.reset(seed=0)
        env.close()
        clear_memory_cache()


def private_mb() -> tuple[float, float]:
    """This process's private resident memory (USS: Private_Clean + Private_Dirty of /proc/self/smaps, after
    ``malloc_trim``), MB, in all and of the store's memory-mapped copies. File pages that another process also
    maps are shared, not counted."""
    import contextlib
    import ctypes
    import re

    from rus_gym.anatomy.cache import MAPPED_SUFFIX

    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)  # freed heap back to the system: what stays is in use
    total = store = 0
    in_store = False
    with open("/proc/self/smaps") as f:
        for line in f:
            if re.match(r"^[0-9a-f]+-[0-9a-f]+ ", line):
                in_store = line.rstrip().endswith(MAPPED_SUFFIX)
            elif line.startswith(("Private_Clean:", "Private_Dirty:")):
                kb = int(line.split()[1])
                total += kb
                store += kb if in_store else 0
    return total / 1024.0, store / 1024.0


def _store_worker(conn: object, env_id: str, warm: int, subject: int, mmap: bool, hold: bool) -> None:
    """One env worker: warm up on ``warm``, then reset onto ``subject`` and step; reports its private memory
    before and after ``subject`` (``hold``: then wait, keeping the subject mapped, until told to exit)."""
    import os

    os.environ["RUS_GYM_MMAP"] = "1" if mmap else "0"
    import gymnasium as gym
    import numpy as np

    import rus_gym  # noqa: F401

    env = gym.make(env_id, subjects=[warm, subject])
    rng = np.random.default_rng(0)

    def episode(s: int) -> None:
        env.reset(seed=0, options={"subject": s})
        for _ in range(20):
            env.step(rng.uniform(-0.2, 0.2, env.action_space.shape))

    episode(warm)
    before = private_mb()
    episode(subject)
    after = private_mb()
    conn.send((before, after))  # type: ignore[attr-defined]
    if hold:
        conn.recv()  # type: ignore[attr-defined]
    env.close()


def store_mb_per_worker(env_id: str, warm: int, subject: int, mmap: bool) -> dict[str, float]:
    """Private memory (MB) that ``subject`` adds to an env worker while another worker already holds it
    (``extra``; ``extra_store``: of that, the store's mapped pages), and to that first worker (``first``)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    out: dict[str, float] = {}
    a_conn, a_child = ctx.Pipe()
    a = ctx.Process(target=_store_worker, args=(a_child, env_id, warm, subject, mmap, True))
    a.start()
    try:
        before, after = a_conn.recv()
        out["first"] = after[0] - before[0]
        b_conn, b_child = ctx.Pipe()
        b = ctx.Process(target=_store_worker, args=(b_child, env_id, warm, subject, mmap, False))
        b.start()
        before, after = b_conn.recv()
        b.join()
        out["extra"] = after[0] - before[0]
        out["extra_store"] = after[1] - before[1]
    finally:
        a_conn.send("exit")
        a.join()
    return out


@register("anatomy.store_mb_per_worker", unit="MB")
def store_mb_per_worker_bench() -> Result:
    """Private memory a subject adds to an extra RusCardiac-v0 env worker when another worker already holds it
    (volumes memory-mapped from the store); reference: the same with private copies (RUS_GYM_MMAP=0). Target
    ≤ 30 MB (issue #18)."""
    from rus_gym.anatomy.params import subject_ids

    env_id = "RusCardiac-v0"
    warm, subject = subject_ids("test")[:2]
    prepare_store(env_id, [warm, subject])
    shared = store_mb_per_worker(env_id, warm, subject, mmap=True)
    private = store_mb_per_worker(env_id, warm, subject, mmap=False)
    return Result(
        round(shared["extra"], 1),
        reference=Reference("private copies (RUS_GYM_MMAP=0)", round(private["extra"], 1), "MB"),
        extra={"extra_worker_store_pages_mb": round(shared["extra_store"], 1),
               "first_worker_mb": round(shared["first"], 1),
               "first_worker_private_copies_mb": round(private["first"], 1), "subject": subject},
    )
