"""The report's matplotlib figures, and their PNG and SVG bytes.

Each figure is drawn on its own Agg canvas (matplotlib.figure.Figure, no pyplot state), one
panel per task; a series keeps its colour (its method's) and line style (its run's) in every
figure. matplotlib is imported only here, and only when a figure is drawn.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd

from pggbench.report.load import Dataset

# Okabe-Ito: distinguishable with the common colour-vision deficiencies. One fixed colour per
# method, so a method looks the same in every figure and every report.
METHOD_COLOURS = {"ddpg": "#D55E00", "her": "#0072B2", "pgg": "#009E73", "pgg-noher": "#CC79A7",
                  "hgg": "#E69F00", "mega": "#56B4E9"}
SPARE_COLOURS = ("#E69F00", "#56B4E9", "#000000", "#F0E442")
RUN_LINESTYLES = ("-", "--", ":", "-.")  # the runs of a side-by-side report
FIGURES = ("distance_steps", "distance_epochs", "success", "pursued_goals")  # figures/<name>.png|svg


def series_styles(data: Dataset) -> dict[str, tuple[str, str]]:
    """(colour, line style) per series: the colour is the method's; the line style is the run's
    where a method appears in several runs (before and after a change), else solid."""
    spare = iter(SPARE_COLOURS * 4)
    colours = dict(METHOD_COLOURS)
    runs = [r.id for r in data.runs]
    methods = list(data.series_method.values())
    styles = {}
    for s in data.series:
        method = data.series_method[s]
        if method not in colours:
            colours[method] = next(spare)
        repeated = methods.count(method) > 1
        style = RUN_LINESTYLES[runs.index(data.series_run[s]) % 4] if repeated else "-"
        styles[s] = (colours[method], style)
    return styles


# -- drawing --------------------------------------------------------------------------------------

def _steps_formatter(value: float, _pos: object) -> str:
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def _panels(n: int, width: float = 5.2, height: float = 3.7, cols: int | None = None):
    from matplotlib.figure import Figure

    cols = cols or min(n, 3)
    rows = math.ceil(n / cols)
    figure = Figure(figsize=(width * cols, height * rows), layout="constrained")
    axes = figure.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return figure, axes


def _n_label(series: str, n: pd.Series) -> str:
    low, high = int(n.min()), int(n.max())
    if low == high:
        return f"{series} (n={high})"
    return f"{series} (n={low}-{high}; o: fewer seeds)"


def _epoch_axis(ax, frame: pd.DataFrame) -> None:
    """A top axis in epochs, where every series of the panel has the same env steps per epoch."""
    from matplotlib.ticker import MaxNLocator

    per_epoch = frame["env_steps"] / frame["epoch"]
    if len(per_epoch) and np.allclose(per_epoch, per_epoch.iloc[0]):
        steps = float(per_epoch.iloc[0])
        top = ax.secondary_xaxis("top", functions=(lambda s: s / steps, lambda e: e * steps))
        top.xaxis.set_major_locator(MaxNLocator(integer=True))
        top.set_xlabel("epoch")


def _curve(ax, x, mean, std, n, colour: str, style: str, label: str, band: bool = True) -> None:
    x, mean, std, n = (np.asarray(v, float) for v in (x, mean, std, n))
    ax.plot(x, mean, color=colour, linestyle=style, linewidth=1.8, label=label)
    if band and np.isfinite(std).any():
        ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.18, linewidth=0)
    fewer = n < n.max()
    if fewer.any():  # never let an average over fewer seeds pass for the full one
        ax.plot(x[fewer], mean[fewer], "o", color=colour, markerfacecolor="white",
                markersize=4, linestyle="none")


def _threshold_lines(ax, thresholds: list[float]) -> None:
    for t in thresholds:
        ax.axhline(t, color="0.3", linestyle=(0, (4, 3)), linewidth=1.0, zorder=1)
        ax.annotate(f"threshold {t:g}", (0.01, t), xycoords=("axes fraction", "data"),
                    xytext=(0, 2), textcoords="offset points", fontsize=8, color="0.3")


def _series_curves(ax, data: Dataset, task: str, in_task: pd.DataFrame, styles: dict, x: str,
                   metric: str, band: bool = True) -> None:
    """One curve per series of the task: the metric's mean over seeds (and its +-std band)."""
    for s in data.series_of(task):
        c = in_task[in_task["series"] == s]
        if len(c):
            _curve(ax, c[x], c[f"{metric}_mean"], c[f"{metric}_std"], c["n"], *styles[s],
                   _n_label(s, c["n"]), band=band)


# -- the figures ----------------------------------------------------------------------------------

def figure_distance(data: Dataset, curves: pd.DataFrame, x: str = "env_steps"):
    """Paper Fig. 3 style: per task, each series' mean final distance over seeds with a +-std
    band, the threshold line; x in env steps (with epochs on top) or in epochs."""
    from matplotlib.ticker import FuncFormatter

    styles = series_styles(data)
    figure, axes = _panels(len(data.tasks))
    for ax, task in zip(axes.flat, data.tasks):
        in_task = curves[curves["task"] == task]
        _series_curves(ax, data, task, in_task, styles, x, "final_distance")
        _threshold_lines(ax, data.thresholds(task))
        ax.set_title(task)
        ax.set_ylabel(data.distance_label(task) + ", mean +- std")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        if x == "env_steps":
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
            _epoch_axis(ax, in_task)
        else:
            from matplotlib.ticker import MaxNLocator

            ax.set_xlabel("epoch")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return figure


def figure_success(data: Dataset, curves: pd.DataFrame):
    """Per task, each series' success rate (mean over seeds) against env steps."""
    from matplotlib.ticker import FuncFormatter

    styles = series_styles(data)
    figure, axes = _panels(len(data.tasks))
    for ax, task in zip(axes.flat, data.tasks):
        in_task = curves[curves["task"] == task]
        # no band: a seed's success rate is mostly 0 or 1, the std says little more
        _series_curves(ax, data, task, in_task, styles, "env_steps", "success_rate", band=False)
        ax.set_title(task)
        ax.set_ylabel("success rate, mean over seeds")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
        _epoch_axis(ax, in_task)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return figure


def figure_pursued(data: Dataset, goals: pd.DataFrame, curves: pd.DataFrame):
    """Per task with goal-choosing series: left, the pursued goal's distance to the target (per
    cycle, or
    per epoch where only metrics.csv has it); right, the evaluation final distance."""
    from matplotlib.ticker import FuncFormatter

    tasks = [t for t in data.tasks if (goals["task"] == t).any()]
    styles = series_styles(data)
    figure, axes = _panels(2 * len(tasks), cols=2)
    for row, task in enumerate(tasks):
        left, right = axes[row]
        in_task = goals[goals["task"] == task]
        series = [s for s in data.series_of(task) if (in_task["series"] == s).any()]
        for s in series:
            g = in_task[in_task["series"] == s]
            # per source: per-cycle and per-epoch points of one series are separate curves
            for i, (_, part) in enumerate(g.groupby("source", sort=False)):
                _curve(left, part["env_steps"], part["pursued_goal_distance_mean"],
                       part["pursued_goal_distance_std"], part["n"], *styles[s],
                       _n_label(s, g["n"]) if i == 0 else "_nolegend_")
            c = curves[(curves["task"] == task) & (curves["series"] == s)]
            _curve(right, c["env_steps"], c["final_distance_mean"], c["final_distance_std"],
                   c["n"], *styles[s], _n_label(s, c["n"]))
        left.set_title(f"{task}: the goal pursued", fontsize=10)
        right.set_title(f"{task}: evaluation (original target)", fontsize=10)
        left.set_ylabel("pursued goal's distance to target")
        right.set_ylabel(data.distance_label(task))
        right.sharey(left)
        for ax in (left, right):
            _threshold_lines(ax, data.thresholds(task))
            ax.set_ylim(bottom=0)
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
    return figure


# -- bytes ----------------------------------------------------------------------------------------

def figure_bytes(figure) -> dict[str, bytes]:
    """The PNG and SVG bytes of figure."""
    import matplotlib

    out = {}
    with matplotlib.rc_context({"svg.hashsalt": "pggbench", "svg.fonttype": "path"}):
        for kind in ("png", "svg"):
            buffer = io.BytesIO()
            # no dates in the files: a report of the same runs is the same bytes
            metadata = {"Date": None} if kind == "svg" else {"Software": None}
            figure.savefig(buffer, format=kind, dpi=130, metadata=metadata)
            out[kind] = buffer.getvalue()
    return out


def report_figures(data: Dataset, curves: pd.DataFrame, goals: pd.DataFrame
                   ) -> dict[str, dict[str, bytes]]:
    """The PNG and SVG bytes of each figure of FIGURES, in that order; pursued_goals only where a
    series recorded goals of its own choice. Each figure is drawn and turned into bytes before the next."""
    makers = {"distance_steps": lambda: figure_distance(data, curves),
              "distance_epochs": lambda: figure_distance(data, curves, x="epoch"),
              "success": lambda: figure_success(data, curves),
              "pursued_goals": lambda: figure_pursued(data, goals, curves)}
    return {name: figure_bytes(makers[name]()) for name in FIGURES
            if name != "pursued_goals" or len(goals)}
