"""The paper pipeline, above evaluation: experiments (collect, pre-train, train, evaluate, tabulate),
their budgets and variants, the paper's figures, and the end-to-end demo with its report.

* :mod:`pinchbot.pipeline.budgets` — ``Budget``, ``BUDGETS``, ``Variant``, the table specs.
* :mod:`pinchbot.pipeline.experiments` — ``Experiment`` (the cached experiment folder), ``run_experiment``.
* :mod:`pinchbot.pipeline.paper_figures` — final shapes (Fig. 4, 5), T-SNE (Fig. 6), CD curves.
* :mod:`pinchbot.pipeline.demo`, :mod:`pinchbot.pipeline.demo_report` — ``pinchbot demo`` and its report.
* :mod:`pinchbot.pipeline.cli` — the ``demo`` and ``experiment`` commands.
"""
