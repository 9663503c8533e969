"""Command line: ``python -m rus_gym.anatomy show ID|PHANTOM --out fig.png``, ``… params ID`` and ``… check``.

``build`` builds and plans them into the disk cache without resetting (before a long training run), in
``--workers`` local processes or, with ``--backend ray [--address ADDR]``, as Ray tasks on a cluster (each
node writes the cache path it sees: a shared file system, or run ``build`` once per node); the first load of
a built volume writes its memory-mapped copy, which every later process of the machine maps read-only
(:mod:`rus_gym.anatomy.cache`);
``import-ct CT.nii.gz [--labels MAP.nii.gz] --out DIR`` imports a CT as a subject directory
(:mod:`rus_gym.anatomy.ct`); ``cache info`` tells the cache's size per kind and
``cache prune [--kind K] [--older-than-days D]`` frees it (``--kind mapped``: only the memory-mapped copies,
rewritten from their entries on the next load).

``show`` draws the skin height map with the keypoints and label slices through the heart, liver and
kidneys (phantoms: through the block); ``params`` prints a subject's parameters (lengths in mm, angles
in degrees, as the CLI edge of the project requires); ``check --split {train,val,test,all} [--env ID]``
builds and plans every subject of a split for each env (:mod:`rus_gym.envs.check`), writes a JSON summary
and exits with status 1 when any subject fails.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from rus_gym.anatomy.params import RANGES, draw_params
from rus_gym.anatomy.phantoms import PHANTOMS, phantom
from rus_gym.anatomy.subject import Subject, make_subject
from rus_gym.errors import UnknownNameError


def _subject(spec: str) -> Subject:
    from pathlib import Path

    from rus_gym.anatomy.imported import load_imported

    if spec.lstrip("-").isdigit():
        return make_subject(int(spec))
    if spec in PHANTOMS:
        return phantom(spec)
    if Path(spec).exists():
        return load_imported(spec)
    raise UnknownNameError("subject", spec, ["<integer id>", *PHANTOMS, "<imported subject directory>"])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rus_gym.anatomy", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sh = sub.add_parser("show", help="draw a subject or phantom to a PNG")
    sh.add_argument("subject", help="subject id (0–1199) or phantom name: " + ", ".join(PHANTOMS))
    sh.add_argument("--out", required=True, help="output PNG path")
    sh.add_argument("--dpi", type=int, default=110)
    pp = sub.add_parser("params", help="print the drawn parameters of a subject id")
    pp.add_argument("subject", type=int)
    ck = sub.add_parser("check", help="build, plan and reset every subject of a split for each env (JSON summary)")
    bd = sub.add_parser("build", help="build and plan a split's subjects into the disk cache (no reset)")
    for p in (ck, bd):
        _subject_set_arguments(p)
    ic = sub.add_parser("import-ct", help="import a CT (HU NIfTI), optionally with its labels, as a subject directory")
    ic.add_argument("ct", help="CT volume in Hounsfield units (.nii or .nii.gz)")
    ic.add_argument("--labels", default=None, help="label map on the CT's grid (default ids: TotalSegmentator total)")
    ic.add_argument("--mapping", default=None,
                    help="mapping file for --labels (YAML/JSON, see rus_gym.anatomy.nifti; default: totalsegmentator)")
    ic.add_argument("--out", required=True, help="output subject directory")
    ic.add_argument("--name", default=None, help="subject name (default: the CT's file name)")
    ic.add_argument("--spacing-mm", type=float, default=None, help="resample to this isotropic voxel size")
    ic.add_argument("--skin-mm", type=float, default=2.0, help="skin thickness (default 2 mm)")
    acc = sub.add_parser("ct-accuracy", help="export virtual subjects as CTs, import them, measure the import")
    acc.add_argument("--subjects", default="1100-1111", help="ids: 1100-1111 or 1,2,3 (default 1100-1111)")
    acc.add_argument("--out", default=None, help="JSON path for the per-subject figures")
    ca = sub.add_parser("cache", help="the disk cache: info, or prune")
    ca.add_argument("action", choices=["info", "prune"])
    ca.add_argument("--kind", default="all", help="all, anatomy, plans or mapped (prune)")
    ca.add_argument("--older-than-days", type=float, default=None, help="prune only entries unused this long")
    ca.add_argument("--dry-run", action="store_true", help="prune: say what would go, delete nothing")
    args = ap.parse_args(argv)
    try:
        if args.cmd in ("check", "build"):
            return _check(args)
        if args.cmd == "cache":
            return _cache(args)
        if args.cmd == "import-ct":
            return _import_ct(args)
        if args.cmd == "ct-accuracy":
            return _ct_accuracy(args)
        if args.cmd == "show":
            from rus_gym.anatomy.views import render_subject

            out = render_subject(_subject(args.subject), args.out, dpi=args.dpi)
            print(f"wrote {out}")
        else:
            for name, value in draw_params(args.subject).as_dict().items():
                unit = RANGES.get(name, (0, 0, ""))[2]
                if unit == "m":
                    print(f"{name}_mm = {float(value) * 1e3:.1f}")
                elif unit == "rad":
                    print(f"{name}_deg = {np.rad2deg(float(value)):.1f}")
                else:
                    print(f"{name} = {value}")
    except (UnknownNameError, ValueError, TypeError, FileNotFoundError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _subject_set_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``check`` and ``build``: which subjects, which envs, how, and where the summary goes."""
    p.add_argument("--split", default="all", help="train, val, test, ood or all (default: all)")
    p.add_argument("--subjects", default=None, help="explicit ids (1,2,3 or 0-95) instead of a split")
    p.add_argument("--env", action="append", default=None, metavar="ID",
                   help="env id (repeatable; default: every env of the suite that plans per subject)")
    p.add_argument("--sample", type=int, default=None, help="K subjects spread evenly over the split")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: the machine's cores; ray: the cluster's CPUs)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: worker processes here; ray: Ray tasks (pip install -e .[distributed])")
    p.add_argument("--address", default=None, help="ray: a running cluster (auto or HOST:PORT; default: local)")
    p.add_argument("--out", default=None, help="JSON summary path (default: <command>_<split>.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> int:
    # the check needs the envs, a layer above anatomy: imported here, at the command line's edge only
    from rus_gym.cli_args import parse_ids
    from rus_gym.envs.check import print_summary, run_check

    ids = parse_ids(args.subjects) if args.subjects else None
    out = args.out or f"{args.cmd}_{args.split if ids is None else 'subjects'}.json"
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"workers={args.workers!r} is invalid; allowed: an integer >= 1")
    if args.backend == "ray":
        doc = _check_ray(args, ids, out)
    else:
        doc = run_check(args.split, args.env, subjects=ids, sample=args.sample, workers=args.workers, out=out,
                        progress=not args.no_progress, reset=args.cmd == "check")
    print_summary(doc)
    print(f"wrote {out}")
    return 1 if doc["n_failed"] else 0


RAY_EXTRA = "pip install -e .[distributed]"
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _ray(address: str | None, workers: int | None) -> Any:
    """Ray, joined to ``address`` or started locally with ``workers`` CPUs; one BLAS thread per worker, the
    project on the workers' import path and this process's cache settings (``RUS_GYM_*``)."""
    import os
    from pathlib import Path

    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"--backend ray needs Ray, which is not installed; install the optional extra: "
                          f"{RAY_EXTRA}, or use --backend local") from exc
    if not ray.is_initialized():
        root = str(Path(__file__).resolve().parents[2])
        env_vars = {**dict.fromkeys(_THREAD_VARS, "1"),
                    "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p),
                    **{k: v for k, v in os.environ.items() if k.startswith("RUS_GYM_")}}
        kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env_vars}, "include_dashboard": False,
                                  "log_to_driver": False, "configure_logging": False}
        if address is not None:
            kwargs["address"] = address
        elif workers is not None:
            kwargs["num_cpus"] = workers
        ray.init(**kwargs)
    return ray


def _check_one(env_id: str, subject: int, reset: bool) -> dict[str, Any]:
    from dataclasses import asdict

    from rus_gym.envs.check import check_subject

    return asdict(check_subject(env_id, subject, reset))


def _check_ray(args: argparse.Namespace, ids: list[int] | None, out: str) -> dict[str, Any]:
    """``check``/``build`` with each (env, subject) a Ray task; the same summary as the local backend."""
    import json
    import time

    from tqdm import tqdm

    from rus_gym.envs.base import resolve_subjects
    from rus_gym.envs.check import SubjectCheck, rus_env_ids, sample_ids, split_ids, summary
    from rus_gym.errors import check_choice
    from rus_gym.files import write_atomic

    known = rus_env_ids()
    envs = list(args.env) if args.env else known
    for e in envs:
        check_choice("env", e, known)
    subjects = sample_ids(resolve_subjects(ids) if ids else split_ids(args.split), args.sample)
    ray = _ray(args.address, args.workers)
    task = ray.remote(num_cpus=1)(_check_one)
    reset = args.cmd == "check"
    t0 = time.perf_counter()
    jobs = [(e, int(s)) for e in envs for s in subjects]
    limit = args.workers or max(int(ray.cluster_resources().get("CPU", 1)), 1)
    rows: dict[tuple[str, int], SubjectCheck] = {}
    pending: dict[Any, tuple[str, int]] = {}
    queue = list(jobs)
    with tqdm(total=len(jobs), desc=args.cmd, unit="subject", disable=args.no_progress) as bar:
        while queue or pending:
            while queue and len(pending) < 2 * limit:  # a bounded window: the driver does not hold 1,000 refs
                job = queue.pop(0)
                pending[task.remote(job[0], job[1], reset)] = job
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                rows[pending.pop(ref)] = SubjectCheck(**ray.get(ref))
                bar.update(1)
                bar.set_postfix_str(f"{sum(not r.ok for r in rows.values())} failed")
    doc = summary([rows[j] for j in jobs], split=args.split if not ids else "explicit", workers=limit,
                  wall_s=time.perf_counter() - t0)
    doc["backend"] = "ray"
    write_atomic(out, json.dumps(doc, indent=1) + "\n")
    return doc


def _import_ct(args: argparse.Namespace) -> int:
    from rus_gym.anatomy.ct import import_ct
    from rus_gym.anatomy.imported import register, save_imported

    res = import_ct(args.ct, args.labels, args.mapping, name=args.name,
                    spacing=None if args.spacing_mm is None else args.spacing_mm * 1e-3,
                    skin_thickness=args.skin_mm * 1e-3)
    out = save_imported(res.subject, args.out, res.info)
    info = res.info
    v = res.subject.coarse
    print(f"imported {args.ct}: {tuple(info['shape_ct'])} → body frame {v.shape} at "
          + " × ".join(f"{s:.2f}" for s in info["spacing_mm"]) + f" mm in {info['seconds']['total']:.1f} s")
    print(f"  sternal notch: {info['sternal_notch']}; landmarks: {', '.join(res.subject.landmarks) or 'none'}")
    found: dict[str, list[str]] = {}
    for k, how in info["keypoints"].items():
        found.setdefault(how, []).append(k)
    for how, names in found.items():
        print(f"  keypoints ({how}): {', '.join(names)}")
    print(f"wrote {out} (subject id {register(out)} in this process); use it as "
          f"gymnasium.make('RusCardiac-v0', subjects=[{str(out)!r}])")
    return 0


def _ct_accuracy(args: argparse.Namespace) -> int:
    import json

    from rus_gym.anatomy.ct import import_accuracy
    from rus_gym.cli_args import parse_ids

    ids = parse_ids(args.subjects)
    doc = import_accuracy(ids)
    print(f"{len(ids)} subjects; min Dice per class: "
          + ", ".join(f"{k} {v:.3f}" for k, v in doc["dice_min"].items()))
    print("max frame offset (x midline, y notch, z couch) mm: "
          + ", ".join(f"{v:.1f}" for v in doc["frame_offset_mm_max"]))
    print("keypoint error mm (median / max):")
    for k, v in doc["keypoint_error_mm"].items():
        print(f"  {k:<15} {v['median']:5.1f} / {v['max']:5.1f}")
    if args.out:
        from pathlib import Path

        from rus_gym.files import write_atomic

        write_atomic(Path(args.out), json.dumps(doc, indent=1).encode())
        print(f"wrote {args.out}")
    return 0


def _cache(args: argparse.Namespace) -> int:
    from rus_gym.anatomy.cache import mapped_budget_bytes, mapped_files, prune_mapped
    from rus_gym.envs.check import cache_summary, prune_cache

    if args.action == "info":
        doc = cache_summary()
        print(f"cache root: {doc['root']}  ({doc['bytes'] / 1e6:.1f} MB in all)")
        for kind, k in sorted(doc["kinds"].items()):
            print(f"  {kind:<16} {int(k['files']):6d} files  {k['bytes'] / 1e6:9.1f} MB")
        mapped = mapped_files()
        print(f"  memory-mapped copies (in anatomy) {len(mapped)} files  "
              f"{sum(n for _, n, _ in mapped) / 1e6:.1f} MB of a {mapped_budget_bytes() / 1e9:.1f} GB budget")
        return 0
    if args.kind == "mapped":
        if args.dry_run:
            age = None if args.older_than_days is None else args.older_than_days * 86400.0
            import time

            gone = [(p, n) for p, n, used in mapped_files() if age is None or time.time() - used > age]
            files, nbytes = len(gone), sum(n for _, n in gone)
        elif args.older_than_days is None:
            files, nbytes = prune_mapped(0)
        else:
            files, nbytes = prune_mapped(1 << 62, older_than_s=args.older_than_days * 86400.0)
        verb = "would remove" if args.dry_run else "removed"
        print(f"{verb} {files} memory-mapped copies ({nbytes / 1e6:.1f} MB); they are rewritten on the next load")
        return 0
    files, nbytes = prune_cache(args.kind, args.older_than_days, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    print(f"{verb} {files} files ({nbytes / 1e6:.1f} MB) of kind {args.kind}; they are rebuilt on demand")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
