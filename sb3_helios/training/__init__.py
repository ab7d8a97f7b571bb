"""Phase II training, one job per module: hyperparameters, run folders, model zips, envs, callbacks, the experiment.

- :mod:`~sb3_helios.training.hyperparams`: ``zoo_configs/<algo>.yml`` loading, ``-params`` overrides, resolution.
- :mod:`~sb3_helios.training.run_folders`: ``<algo>/<env>_<N>`` run ids, snapshots to resume, the run's own settings.
- :mod:`~sb3_helios.training.zips`: atomic saves, zip checks, loading a zip as its method.
- :mod:`~sb3_helios.training.envs`: the vec envs (SB3's ``make_vec_env``) and the priors they need.
- :mod:`~sb3_helios.training.callbacks`: checkpoints, the subtask evaluation, the logger.
- :mod:`~sb3_helios.training.experiment`: :func:`plan_run` and :func:`train`.
"""

from sb3_helios.training.experiment import RunPlan, TrainResult, plan_run, train

__all__ = ["RunPlan", "TrainResult", "plan_run", "train"]
