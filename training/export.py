"""Write a zoo entry from a training run: ``python -m training.export RUN_DIR --name RusCardiac-v0/ppo``.

Copies the run's best model on the ``val`` subjects (``--model final`` for the last one) to
``policies/zoo/<name>/model.zip`` with its VecNormalize statistics, writes ``meta.json`` (command,
env id and kwargs, spaces, training time, timesteps, commit, versions, best evaluation) and
``curve.png`` (evaluation mean ± std over timesteps, and the training episode returns).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import shlex
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from policies.zoo import ZOO_DIR, load_file
from rus_gym.errors import CorruptFileError, RusGymError, check_choice

from .callbacks import latest_checkpoint
from .envs import env_accepts
from .train import fine_tuning_resumes

__all__ = ["export_run", "main", "plot_curve"]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*(/[A-Za-z0-9][A-Za-z0-9_.\-]*){1,2}$")


def _read_monitor(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(episode returns, episode lengths) of one ``*.monitor.csv``."""
    with path.open() as f:
        first = f.readline()
        if not first.startswith("#"):
            f.seek(0)
        rows = list(csv.DictReader(f))
    return np.array([float(r["r"]) for r in rows]), np.array([int(r["l"]) for r in rows])


def plot_curve(run_dir: str | Path, out_png: str | Path, title: str = "") -> Path:
    """Plot the run's training curve to ``out_png``: evaluation mean ± std (``eval/evaluations.npz``)
    and the training episode returns against timesteps (``monitor/*.monitor.csv``).

    Raises:
        FileNotFoundError: the run has neither an evaluation log nor monitor files.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    eval_file = run_dir / "eval" / "evaluations.npz"
    monitors = sorted((run_dir / "monitor").glob("*.monitor.csv"))
    if not eval_file.is_file() and not monitors:
        raise FileNotFoundError(
            f"run_dir={str(run_dir)!r} has no eval/evaluations.npz and no monitor/*.monitor.csv"
        )
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    if monitors:
        n_envs = len(monitors)
        labelled = False
        for m in monitors:
            returns, lengths = _read_monitor(m)
            if len(returns):
                # Each env's episodes, on the shared time axis (every env advances one step per step).
                ax.plot(
                    np.cumsum(lengths) * n_envs,
                    returns,
                    ".",
                    ms=2,
                    alpha=0.4,
                    color="0.5",
                    label=None if labelled else "training episodes",
                )
                labelled = True
    if eval_file.is_file():
        with np.load(eval_file) as data:
            t, results = data["timesteps"], data["results"]
        mean, std = results.mean(axis=1), results.std(axis=1)
        ax.plot(t, mean, "-o", ms=3, color="C0", label="periodic evaluation (mean)")
        ax.fill_between(t, mean - std, mean + std, color="C0", alpha=0.2, label="± std")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower right", fontsize=8)
    else:  # a run stopped before any episode ended or any evaluation ran
        ax.text(0.5, 0.5, "no finished episode and no evaluation yet", transform=ax.transAxes, ha="center",
                va="center", color="0.4")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def _model_file(run_dir: Path, which: str) -> Path:
    check_choice("model", which, ("best", "final", "latest", "bc"))
    if which == "latest":
        return latest_checkpoint(run_dir / "checkpoints").model
    path = run_dir / f"{which}_model.zip"
    if not path.is_file():
        raise FileNotFoundError(f"model={which!r}: {path} does not exist; allowed: best, final, latest, bc (with "
                                "--bc-expert)")
    return path


def _meta(run_dir: Path, doc: dict[str, Any], model_file: Path, which: str) -> dict[str, Any]:
    config = doc["config"]
    status_file = run_dir / "status.json"
    status = json.loads(status_file.read_text()) if status_file.is_file() else {}
    model = load_file(model_file)
    best = None
    eval_file = run_dir / "eval" / "evaluations.npz"
    fine_tuned = fine_tuning_resumes(doc)
    since = int(fine_tuned[-1]["num_timesteps"]) if fine_tuned else -1
    if eval_file.is_file():
        with np.load(eval_file) as data:
            keep = data["timesteps"] > since  # the evaluations of the task the model was last trained on
            means, steps = data["results"][keep].mean(axis=1), data["timesteps"][keep]
            if len(means):
                best = {"mean_reward": float(means.max()), "timesteps": int(steps[int(means.argmax())])}
    return {
        "algo": config["algo"],
        "env_id": config["env_id"],
        "env_kwargs": config["env_kwargs"],
        "command": shlex.join(doc["command"]),
        "resume_commands": [shlex.join(r["command"]) for r in doc.get("resumes", [])],
        "fine_tuning": [{"num_timesteps": r["num_timesteps"], **r["env_kwargs_changed"]} for r in fine_tuned],
        "observation_space": str(model.observation_space),
        "action_space": str(model.action_space),
        "policy": config["hyperparams"]["policy"],
        "model": which,
        "model_timesteps": int(model.num_timesteps),
        "timesteps": int(status.get("num_timesteps", model.num_timesteps)),
        "training_time_s": float(status.get("train_time_s", float("nan"))),
        "n_envs": config["n_envs"],
        "seed": config["seed"],
        "best_eval": best,
        "eval_subjects": "val" if env_accepts(config["env_id"], "subjects") else None,
        "git_commit": doc.get("git_commit"),
        "git_dirty": doc.get("git_dirty"),
        "versions": doc.get("versions"),
        "host": doc.get("host"),
        "warm_start": _warm_start_record(run_dir),
        "behaviour_cloning": _bc_record(run_dir),
    }


def _bc_record(run_dir: Path) -> dict[str, Any] | None:
    """What ``DIR/bc.json`` says (:mod:`training.bc`: the expert, its steps, the held-out action error, the wall
    time, which ``training_time_s`` includes), without the per-epoch losses."""
    path = run_dir / "bc.json"
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    record.pop("train_loss", None)
    return record


def _warm_start_record(run_dir: Path) -> dict[str, Any] | None:
    """What ``DIR/warm_start.json`` says (:mod:`training.warm_start`), with the source's training time and
    timesteps lifted out of its zoo meta (the new run's ``training_time_s`` is its own; add the source's for
    the whole budget)."""
    path = run_dir / "warm_start.json"
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    src = record.pop("source_meta", None) or {}
    record["source_training_time_s"] = src.get("training_time_s")
    record["source_timesteps"] = src.get("model_timesteps", src.get("timesteps"))
    record["source_command"] = src.get("command")
    return record


def export_run(run_dir: str | Path, name: str, zoo_dir: str | Path = ZOO_DIR, which: str = "best") -> Path:
    """Write the zoo entry ``name`` (``<env id>/<algo>[/<variant>]``) from ``run_dir``; returns its directory.

    Raises:
        ValueError: ``name`` is malformed, or does not start with the run's env id.
        FileNotFoundError: the run has no such model or no config.yaml.
    """
    run_dir = Path(run_dir)
    if not _NAME_RE.match(name):
        raise ValueError(
            f"name={name!r} is not valid; allowed: <env id>/<algo>[/<variant>], e.g. RusCardiac-v0/ppo"
        )
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        raise FileNotFoundError(
            f"run_dir={str(run_dir)!r} holds no config.yaml; allowed: a training run directory"
        )
    doc = yaml.safe_load(config_file.read_text())
    env_id = doc["config"]["env_id"]
    if name.split("/")[0] != env_id:
        raise ValueError(f"name={name!r} must start with the run's env id {env_id!r}")
    model_file = _model_file(run_dir, which)
    meta = _meta(run_dir, doc, model_file, which)
    dest = Path(zoo_dir) / name
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(model_file, dest / "model.zip")
    vecnorm = _vecnormalize_file(run_dir, model_file, which)
    if vecnorm is not None:
        shutil.copyfile(vecnorm, dest / "vecnormalize.pkl")
    elif (dest / "vecnormalize.pkl").exists():
        (dest / "vecnormalize.pkl").unlink()
    (dest / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    plot_curve(run_dir, dest / "curve.png", title=f"{name} ({meta['algo']}, {meta['timesteps']} steps)")
    return dest


def _vecnormalize_file(run_dir: Path, model_file: Path, which: str) -> Path | None:
    """The VecNormalize statistics that go with the exported model (``None`` without normalisation).

    The training run saves ``best_vecnormalize.pkl`` with each new best model and
    ``final_vecnormalize.pkl`` with the final one."""
    if which == "latest":
        return latest_checkpoint(run_dir / "checkpoints").vecnormalize
    path = run_dir / f"{which}_vecnormalize.pkl"
    return path if path.is_file() else None


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m training.export RUN_DIR --name ENV/ALGO [--model best|final|latest] [--zoo DIR]``."""
    p = argparse.ArgumentParser(prog="python -m training.export", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--name", required=True, help="zoo entry name, e.g. RusCardiac-v0/ppo")
    p.add_argument("--model", default="best", choices=("best", "final", "latest", "bc"),
                   help="best (val), final, latest (checkpoint) or bc (the cloned policy of --bc-expert)")
    p.add_argument("--zoo", default=str(ZOO_DIR), help="zoo directory (default policies/zoo)")
    args = p.parse_args(argv)
    try:
        dest = export_run(args.run_dir, args.name, args.zoo, args.model)
    except (RusGymError, CorruptFileError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(dest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
