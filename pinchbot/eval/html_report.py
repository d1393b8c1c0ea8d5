"""A browsable report: one self-contained ``report.html`` (plotly's JavaScript inlined, so it opens
without a network) beside the Markdown report of ``pinchbot demo`` and ``pinchbot eval``.

It holds the report's text and result table; for every episode that kept its observed clouds
(``EvalConfig.save_clouds``, the default) one 3D view a reader can turn, the clay beside its goal,
whose slider (or play button) steps through the clouds observed before each pinch, from the
cylinder to the final bowl it opens on; and the per-goal curves of the Chamfer distance to the goal
over the episode (mean ± std over the episodes of each evaluation folder).

Clouds are drawn in mm about the goal's bowl axis, sub-sampled with a fixed seed (``FINAL_POINTS``
for the final clay and the goal, ``FRAME_POINTS`` for the other frames, at most ``MAX_FRAMES``
frames evenly spread over the episode, the first and last included) and stored as float32 arrays
(plotly encodes them in base64): a 30-pinch episode adds about 0.2 MB to the page, which starts at
plotly.js's 4.8 MB. A plot is drawn when it scrolls near the window (``LAZY_JS``), so a report of
many episodes opens quickly and stays within the browser's WebGL contexts.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinchbot.eval.eval_dir import clouds_path, final_metrics, load_episodes
from pinchbot.eval.tables import eval_summary
from pinchbot.metrics import bowl_axis_xy
from pinchbot.utils.io import atomic_write_text

REPORT_HTML = "report.html"
FINAL_POINTS = 1024
FRAME_POINTS = 512
MAX_FRAMES = 40
CLAY, GOAL = "#a0522d", "#9e9e9e"
STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
table { border-collapse: collapse; font-size: 0.85em; margin: 1em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }
section.episode { border-top: 1px solid #ddd; margin-top: 1.5em; }
div.plot { min-height: 380px; }
"""


@dataclass
class EpisodeView:
    """One episode of the report: a heading and its clouds (the evaluation's ``.npz``: ``clouds``
    (T+1, N, 3) [m] observed before every pinch and at the end, ``goal`` (N, 3) [m])."""

    title: str
    npz: Path


def episode_views(eval_dir: str | Path, label: str = "") -> list[EpisodeView]:
    """The episodes of an evaluation folder that kept their clouds, in goal and run order."""
    views = []
    for r in sorted(load_episodes(eval_dir), key=lambda r: (float(r["goal_cm"]), int(r["run"]))):
        npz = clouds_path(eval_dir, r)
        if npz is None or not npz.exists():
            continue
        final = final_metrics(r)
        views.append(
            EpisodeView(
                f"{label}{float(r['goal_cm']):g} cm goal, run {r['run']}: {r['n_actions']} pinches, "
                f"stopped by {r['stop_reason']}, final CD {final['cd_mm']:.1f} mm",
                npz,
            )
        )
    return views


def _mm(cloud: np.ndarray, axis_xy: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(N, 3) [m] -> (n, 3) float32 [mm] about the bowl axis, a fixed-seed sub-sample."""
    cloud = np.asarray(cloud, dtype=np.float64)
    if len(cloud) > n:
        cloud = cloud[np.random.default_rng(seed).choice(len(cloud), n, replace=False)]
    out = 1000.0 * (cloud - np.array([axis_xy[0], axis_xy[1], 0.0]))
    return out.astype(np.float32)


def _scatter(points: np.ndarray, name: str, colour: str, size: float = 2.0, opacity: float = 1.0):
    import plotly.graph_objects as go

    return go.Scatter3d(
        x=points[:, 0],
        y=points[:, 1],
        z=points[:, 2],
        mode="markers",
        name=name,
        marker={"size": size, "color": colour, "opacity": opacity},
    )


def _scene(lo: np.ndarray, hi: np.ndarray) -> dict:
    axes = {a: {"range": [float(lo[i]), float(hi[i])], "title": f"{a} [mm]"} for i, a in enumerate("xyz")}
    return {
        "xaxis": axes["x"],
        "yaxis": axes["y"],
        "zaxis": axes["z"],
        "aspectmode": "manual",
        "aspectratio": {k: float((hi[i] - lo[i]) / (hi[0] - lo[0])) for i, k in enumerate("xyz")},
    }


def _bounds(*clouds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    allp = np.concatenate(clouds)
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.05 * (hi - lo).max()
    half = max(hi[0] - lo[0], hi[1] - lo[1]) / 2 + pad  # x and y on one scale
    mid = (lo + hi) / 2
    return np.array([mid[0] - half, mid[1] - half, lo[2] - pad]), np.array(
        [mid[0] + half, mid[1] + half, hi[2] + pad]
    )


def episode_figure(clouds: np.ndarray, goal: np.ndarray):
    """One 3D scene: the clay (left) beside its goal (right, grey) on one scale; a slider (and play)
    over the observed clouds shows the bowl forming, and it opens on the final clay."""
    import plotly.graph_objects as go

    axis = bowl_axis_xy(goal)
    idx = np.unique(np.linspace(0, len(clouds) - 1, min(MAX_FRAMES, len(clouds))).round().astype(int))
    frames = {int(i): _mm(clouds[i], axis, FRAME_POINTS, seed=int(i)) for i in idx[:-1]}
    frames[int(idx[-1])] = _mm(clouds[-1], axis, FINAL_POINTS)
    target = _mm(goal, axis, FINAL_POINTS)
    lo, hi = _bounds(target, *frames.values())
    shift = 1.15 * (hi[0] - lo[0])  # the goal beside the clay, along x
    target[:, 0] += shift
    hi[0] += shift
    last = int(idx[-1])
    label = {"showarrow": False, "z": float(hi[2]), "y": 0.0, "font": {"size": 12}}
    fig = go.Figure(
        data=[_scatter(target, "goal", GOAL), _scatter(frames[last], "clay", CLAY)],
        frames=[
            go.Frame(data=[_scatter(p, "clay", CLAY)], traces=[1], name=str(i)) for i, p in frames.items()
        ],
    )
    animate = {"mode": "immediate", "frame": {"duration": 300, "redraw": True}, "transition": {"duration": 0}}
    scene = _scene(lo, hi)
    scene["camera"] = {"eye": {"x": 0.15, "y": -1.25, "z": 0.75}}  # x to the right: clay, then goal
    scene["annotations"] = [{**label, "x": 0.0, "text": "clay"}, {**label, "x": float(shift), "text": "goal"}]
    fig.update_layout(
        template="none",
        height=480,
        margin={"l": 0, "r": 0, "t": 10, "b": 0},
        scene=scene,
        showlegend=False,
        updatemenus=[
            {
                "type": "buttons",
                "showactive": False,
                "x": 0.0,
                "y": 0.0,
                "buttons": [
                    {"label": "play", "method": "animate", "args": [None, {**animate, "fromcurrent": True}]},
                    {"label": "pause", "method": "animate", "args": [[None], animate]},
                ],
            }
        ],
        sliders=[
            {
                "active": len(frames) - 1,
                "currentvalue": {"prefix": "clay after pinches: "},
                "pad": {"t": 10, "l": 120},
                "steps": [
                    {"label": str(i), "method": "animate", "args": [[str(i)], animate]} for i in frames
                ],
            }
        ],
    )
    return fig


def _padded(series: list[list[float]]) -> np.ndarray:
    t = max(len(s) for s in series)
    return np.array([list(s) + [s[-1]] * (t - len(s)) for s in series], dtype=np.float64)


def curves_figure(variants: dict, goals_cm):
    """CD to the goal over the executed pinches, mean ± std over episodes: a panel per goal, a line per
    variant (``{label: eval_dir}``)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    goals = [float(g) for g in goals_cm]
    fig = make_subplots(rows=1, cols=len(goals), subplot_titles=[f"{g:g} cm goal" for g in goals])
    palette = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
    for col, g in enumerate(goals, start=1):
        for k, (label, eval_dir) in enumerate(variants.items()):
            recs = load_episodes(eval_dir, g)
            if not recs:
                continue
            cd = _padded([[r["initial"]["cd_mm"]] + [s["cd_mm"] for s in r["steps"]] for r in recs])
            x = np.arange(cd.shape[1], dtype=np.float32)
            mean, std = cd.mean(0).astype(np.float32), cd.std(0).astype(np.float32)
            colour = palette[k % len(palette)]
            band = {"fill": "toself", "line": {"width": 0}, "fillcolor": colour, "opacity": 0.15}
            fig.add_trace(
                go.Scatter(
                    x=np.concatenate([x, x[::-1]]),
                    y=np.concatenate([mean + std, (mean - std)[::-1]]),
                    hoverinfo="skip",
                    showlegend=False,
                    **band,
                ),
                row=1,
                col=col,
            )
            fig.add_trace(
                go.Scatter(
                    x=x,
                    y=mean,
                    name=label,
                    legendgroup=label,
                    showlegend=col == 1,
                    line={"color": colour},
                    hovertemplate=f"{label}, {len(recs)} episodes: %{{y:.1f}} mm after %{{x}} pinches",
                ),
                row=1,
                col=col,
            )
        fig.update_xaxes(title_text="pinches executed", row=1, col=col)
    fig.update_yaxes(title_text="CD to goal [mm] (mean ± std)", row=1, col=1)
    fig.update_layout(template="none", height=380, margin={"l": 60, "r": 20, "t": 40, "b": 50})
    return fig


# Each plot's figure is JSON in the page; a plot is drawn when it scrolls near the view and a 3D one
# freed again when it leaves (browsers keep only ~16 WebGL contexts per page: a report of many
# episodes drawn at once would lose its first views).
LAZY_JS = """
(function () {
  var config = {displaylogo: false, responsive: true};
  function draw(div) {
    if (div._fullLayout || div.dataset.busy) return;
    div.dataset.busy = "1";
    var fig = JSON.parse(document.getElementById(div.id + "-figure").textContent);
    Plotly.newPlot(div, {data: fig.data, layout: fig.layout, frames: fig.frames, config: config})
      .then(function () { div.dataset.drawn = "1"; delete div.dataset.busy; });
  }
  function free(div) {
    if (div._fullLayout && !div.dataset.busy && div.classList.contains("webgl")) Plotly.purge(div);
  }
  var watch = new IntersectionObserver(function (entries) {
    entries.forEach(function (e) { e.isIntersecting ? draw(e.target) : free(e.target); });
  }, {rootMargin: "400px"});
  document.querySelectorAll("div.plot").forEach(function (div) { watch.observe(div); });
})();
"""


def _plot(fig, div_id: str, webgl: bool = False) -> str:
    """The plot's (empty) div and its figure as JSON, for ``LAZY_JS`` to draw."""
    figure = fig.to_json().replace("</", "<\\/")  # nothing inside may close the script element
    cls = "plot webgl" if webgl else "plot"
    return (
        f'<div class="{cls}" id="{div_id}"></div>'
        f'<script type="application/json" id="{div_id}-figure">{figure}</script>'
    )


def write_html_report(
    path: str | Path,
    title: str,
    markdown_text: str,
    episodes: list[EpisodeView],
    curves: dict,
    goals_cm,
) -> Path:
    """Write the self-contained page ``path`` (atomically); -> ``path``.

    markdown_text: the report's text and tables (rendered with Python-Markdown, ``tables``);
    episodes: one section each (``id="episode-K"``, its 3D view ``episode-K-view``);
    curves: ``{label: eval_dir}`` drawn per goal of ``goals_cm`` (``curves``).
    """
    import markdown
    import plotly.offline

    parts = [f"<h1>{html.escape(title)}</h1>", markdown.markdown(markdown_text, extensions=["tables"])]
    parts.append(
        f"<h2>Episodes ({len(episodes)})</h2><p>Each view turns with the mouse; the slider (or play) "
        "steps through the clouds observed before each pinch, ending on the final clay beside its goal "
        "(mm, about the goal's bowl axis).</p>"
    )
    for k, ep in enumerate(episodes):
        with np.load(ep.npz) as z:
            clouds, goal = z["clouds"], z["goal"]
        parts.append(
            f'<section class="episode" id="episode-{k}"><h3>{html.escape(ep.title)}</h3>'
            f"{_plot(episode_figure(clouds, goal), f'episode-{k}-view', webgl=True)}</section>"
        )
    parts.append(f"<h2>Per-goal curves</h2>{_plot(curves_figure(curves, goals_cm), 'curves')}")
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{STYLE}</style>"
        f'<script type="text/javascript">{plotly.offline.get_plotlyjs()}</script></head>'
        f"<body>{''.join(parts)}<script>{LAZY_JS}</script></body></html>\n"
    )
    path = Path(path)
    atomic_write_text(path, page)
    return path


def write_eval_html(eval_dir: str | Path, markdown_text: str | None = None) -> Path:
    """``EVAL_DIR/report.html``: the summary table, every episode that kept its clouds, the curves."""
    eval_dir = Path(eval_dir)
    recs = load_episodes(eval_dir)
    if not recs:
        raise ValueError(f"{eval_dir}: no finished episodes to report")
    if markdown_text is None:
        markdown_text = eval_summary(eval_dir).markdown()
    goals = sorted({float(r["goal_cm"]) for r in recs})
    return write_html_report(
        eval_dir / REPORT_HTML,
        f"PinchBot evaluation: {eval_dir.name}",
        markdown_text,
        episode_views(eval_dir),
        {eval_dir.name: eval_dir},
        goals,
    )
