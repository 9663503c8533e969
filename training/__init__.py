"""Training SB3 agents on the suite's environments (any registered Gymnasium env id works).

- ``python -m training.train`` — the training CLI (:mod:`training.train`): vectorised envs, evaluation on
  the ``val`` subjects, checkpoints, resume after SIGINT/SIGTERM, TensorBoard, ``DIR/config.yaml``;
- :mod:`training.config` — the typed, frozen run configuration and the per-env hyperparameter YAML files
  in ``training/hyperparams/{ppo,sac,td3}.yml``;
- :mod:`training.envs` — building the training and evaluation envs;
- :mod:`training.callbacks` — graceful stop, checkpoint files, resumable evaluation log, progress bar;
- ``python -m training.export RUN_DIR --name ENV/ALGO`` — a zoo entry in ``policies/zoo/`` from a run;
- :mod:`training.bench` — training throughput benchmarks.
"""
