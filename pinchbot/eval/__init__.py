"""Evaluation: closed-loop evaluation on held-out goals, the paper's tables and plots.

* :mod:`pinchbot.eval.goals` — held-out goal demonstrations and the evaluation seed scheme.
* :mod:`pinchbot.eval.runner` — ``evaluate(policy, out_dir, EvalConfig(...))`` (workers, resume).
* :mod:`pinchbot.eval.tables` — Tables I-III and per-evaluation summaries from episode files.
* :mod:`pinchbot.eval.plots` — PNG figures.

The metrics themselves (CD, EMD, the bowl diameter) are ground-floor facts: :mod:`pinchbot.metrics`.
The paper pipeline that trains and evaluates everything is :mod:`pinchbot.pipeline`.
"""
