"""Phase II training, one job per module: hyperparameters, run folders, model zips, envs, callbacks, the experiment.

- :mod:`~sb3_helios.training.hyperparams`: ``zoo_configs/<algo>.yml`` loading, ``-params`` overrides, resolution.
- :mod:`~sb3_helios.training.run_folders`: ``<algo>/<env>_<N>`` run ids, snapshots to resume, the run's own settings.
- :mod:`~sb3_helios.training.zips`: atomic saves, zip checks, loading a zip as its method.
- :mod:`~sb3_helios.training.envs`: the vec envs (SB3's ``make_vec_env``) and the priors they need.
- :mod:`~sb3_helios.training.evaluation`: the evaluation protocol of ``train``, ``bench`` and ``evaluate``.
- :mod:`~sb3_helios.training.callbacks`: checkpoints, the subtask evaluation (``evaluations.npz``), the logger.
- :mod:`~sb3_helios.training.experiment`: :class:`RunConfig` (one frozen object of settings), :func:`plan_run`, :func:`train`.
"""

from sb3_helios.training.experiment import RunConfig, RunPlan, TrainResult, plan_run, run_training, train

__all__ = ["RunConfig", "RunPlan", "TrainResult", "plan_run", "run_training", "train"]
