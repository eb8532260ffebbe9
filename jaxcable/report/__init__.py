r"""Reports: figures in the style of the paper, paper comparisons computed from results, and
the ``figures`` pipeline.

* :mod:`~jaxcable.report.plots`: Matplotlib figures of sweep and rollout datasets (no pyplot);
* :mod:`~jaxcable.report.comparison`: the README's paper-comparison numbers from datasets;
* :mod:`~jaxcable.report.stats`: confidence intervals of study shares (Wilson) and of paired
  differences between planning variants (Newcombe), pure NumPy;
* :mod:`~jaxcable.report.figures`: regenerate ``figures/`` and the README blocks.

Imports the engine layers and :mod:`jaxcable.io`; never the CLI.
"""

from jaxcable.report import comparison, plots, stats

__all__ = ["comparison", "plots", "stats"]
