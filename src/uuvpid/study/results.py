"""`StudyResult`: what `uuvpid.study.pipeline.reproduce` returns, with ``.plot()``.

A dict (the run facts of ``run.json`` plus ``metrics`` and ``report``, as before) that also
carries the run directory and the evaluation (`uuvpid.study.evaluate.EvalResult`), so the study
draws itself like the other stages' results (`uuvpid.plotting.Plot`).
"""

from __future__ import annotations

from pathlib import Path

from ..plotting import Plot
from ..rundir import RunDir
from .evaluate import EvalResult

__all__ = ["StudyResult"]


class StudyResult(dict):
    """The run facts of a study (a dict), its run directory ``out`` and its ``evaluation``."""

    def __init__(self, facts: dict, *, out: str | Path, evaluation: EvalResult):
        super().__init__(facts)
        self.out = Path(out)
        self.evaluation = evaluation

    def plot(
        self, scenario: str | None = None, *, kind: str = "mse", controller: str | None = None, ax=None
    ) -> Plot:
        """One figure of the study: a scenario's (``kind`` "mse", "stability", "errors", as
        `uuvpid.study.evaluate.EvalResult.plot`) or the training curves of every variant trained
        into ``out/train`` (``kind="training"``)."""
        if kind != "training":
            return self.evaluation.plot(scenario, kind=kind, controller=controller, ax=ax)
        from ..learning.train_plot import plot_training_curves
        from .plots import read_train_logs

        logs = read_train_logs(RunDir(self.out).train())
        if not logs:
            raise ValueError(f"{self.out}: no training log to draw (train/*/train_log.csv)")
        return Plot.of(plot_training_curves(logs, ax=ax))
