"""``pinchbot demo``: the whole method end to end on the built-in clay simulator.

Stages (each cached in ``--out``, so an interrupted demo resumes where it stopped):

1. collect 20 demonstrations with the scripted demonstrator (heights 5-8 cm, diameters 7-12 cm)
   and, by default, observe every state through the simulated five-camera rig
   (``--observation cameras``; ``oracle``: exact surface samples instead);
2. pre-train a small DP3 PointNet encoder on reconstruction (built-in offline corpus);
3. train a ``cpu-small`` goal-conditioned diffusion policy from it (binary termination, the
   polar-step action frame counted in the ring's direction, with rotation augmentation; the fast
   recipe ``FAST_RECIPE`` of docs/training.md, in a fresh worker process); it stops on the plateau rule
   (``policy.termination=plateau``: gamma +1 once the observed CD to the goal stopped improving;
   docs/termination.md says why the chunk's own gamma is not used);
4. evaluate it closed-loop with collision projection on unseen goals of 7, 8, 9, 10, 11 and 12 cm
   (9 and 11 lie between the paper's diameters), three episodes each from 5.5, 6.5 and 7.5 cm
   cylinders (goals: demonstrator runs with held-out seeds), and the demonstrator itself on the
   same goals;
5. print the result table and write ``report.md`` with figures.

It reuses the experiment machinery of ``pinchbot.pipeline.experiments``: the same cache layout, so
``pinchbot experiment ... --out DIR`` can continue from a demo's folder.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from pinchbot.pipeline.budgets import BUDGETS, FAST_RECIPE, Variant
from pinchbot.pipeline.demo_report import write_report
from pinchbot.pipeline.experiments import Experiment
from pinchbot.utils.lock import FolderLock

DEMO_GOALS_CM = (7.0, 8.0, 9.0, 10.0, 11.0, 12.0)
# Camera observations cost the demo about 4.5 minutes on 2 idle cores (15.5 vs 11 min, docs/perception.md),
# under the 5 minutes that make them worth it: they are what a robot sees.
DEMO_OBSERVATION = "cameras"
# Stage durations [s] for the time-left estimate, measured on 2 idle cores (oracle observations;
# with cameras the demonstrations are also observed through the rig and every episode step is).
PLAN_S = {"demonstrations": 30, "pre-training": 25, "training": 630, "evaluation": 80, "report": 10}
CAMERA_PLAN_S = {"demonstrations": 125, "evaluation": 150}
QUICK_PLAN_S = {"demonstrations": 15, "pre-training": 20, "training": 40, "evaluation": 45, "report": 10}
QUICK_CAMERA_PLAN_S = {"demonstrations": 25, "evaluation": 60}
# The demo's additions to the fast training recipe (inference only): the plateau termination, its
# window 12 actions instead of 8 while the policy's own gamma says it is still working (a slow ring in
# the middle of a wide bowl is not a finished bowl; docs/training.md).
DEMO_TRAIN_OVERRIDES = ("policy.termination=plateau", "policy.plateau_window_working=12")


def demo_budget(quick: bool):
    """The demo's sizes; ``--quick`` is the experiments' ``tiny`` smoke budget on 2 demonstrations (each
    is also observed through the five cameras, the smoke run's longest stage)."""
    if quick:
        tiny = BUDGETS["tiny"]
        return replace(
            tiny, name="demo-quick", n_demos=2, train_overrides=tiny.train_overrides + DEMO_TRAIN_OVERRIDES
        )
    # The cpu budget's sizes with the fast training recipe, 3 episodes per goal (heights 5.5, 6.5, 7.5 cm).
    return replace(
        BUDGETS["cpu"],
        name="demo",
        runs=3,
        goals_cm=DEMO_GOALS_CM,
        train_overrides=FAST_RECIPE + DEMO_TRAIN_OVERRIDES,
    )


class _Clock:
    """Stage timer with an estimate of the time left (the planned durations of the stages to come)."""

    def __init__(self, plan: dict[str, float]):
        self.plan, self.done, self.t0 = plan, set(), time.time()

    def start(self, name: str) -> None:
        left = sum(v for k, v in self.plan.items() if k not in self.done)
        print(f"\n== {name}  (elapsed {_fmt(time.time() - self.t0)}, about {_fmt(left)} left)", flush=True)

    def stop(self, name: str) -> None:
        self.done.add(name)


def _fmt(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    return f"{m}m{s:02d}s"


def run_demo(
    out: str | Path, quick: bool = False, workers: int | None = None, observation: str = DEMO_OBSERVATION
) -> dict:
    """Run (or resume) the demo in ``out``; returns the summary dict written to ``summary.json``.

    observation: "cameras" (default: the demonstrations and the evaluated policy see the simulated
    five-camera rig's fused clouds, what a robot sees; docs/perception.md) or "oracle" (exact surface
    samples; about 4.5 minutes faster)."""
    budget = replace(demo_budget(quick), observation=observation)
    lock = FolderLock(out, "the demo folder").acquire()  # noqa: F841  (held until this call returns)
    exp = Experiment(Path(out), budget, workers=workers)
    variant = Variant("pointnet")
    plan = dict(QUICK_PLAN_S if quick else PLAN_S)
    if observation == "cameras":
        plan.update(QUICK_CAMERA_PLAN_S if quick else CAMERA_PLAN_S)
    clock = _Clock(plan)

    clock.start("demonstrations")
    exp.demos()
    clock.stop("demonstrations")
    clock.start("pre-training")
    exp.pretrained_encoder(variant.encoder)
    clock.stop("pre-training")
    clock.start("training")
    exp.policy_in_worker(variant)
    clock.stop("training")
    clock.start("evaluation")
    policy_eval = exp.evaluation(variant, projection=True)
    demo_eval = exp.demonstrator_row().eval_dir
    clock.stop("evaluation")
    clock.start("report")
    summary = write_report(exp.out, policy_eval, demo_eval, budget.goals_cm, budget.observation)
    clock.stop("report")
    print(f"\nfinished in {_fmt(time.time() - clock.t0)}")
    return summary
