"""Evaluation: metrics, closed-loop evaluation on held-out goals, the paper's tables and figures.

* :mod:`pinchbot.metrics` — CD, EMD, the bowl-diameter circle.
* :mod:`pinchbot.eval.goals` — held-out goal demonstrations and the evaluation seed scheme.
* :mod:`pinchbot.eval.runner` — ``evaluate(policy, out_dir, EvalConfig(...))`` (workers, resume).
* :mod:`pinchbot.eval.tables` — Tables I-III and per-evaluation summaries from episode files.
* :mod:`pinchbot.eval.plots`, :mod:`pinchbot.eval.paper_figures` — PNG figures.
* :mod:`pinchbot.eval.experiments` — ``pinchbot experiment NAME``: train, evaluate, tabulate.
"""
