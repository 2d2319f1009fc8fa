"""The report's matplotlib figures, and their PNG, SVG and PDF bytes.

Each figure is drawn on its own Agg canvas (matplotlib.figure.Figure, no pyplot state), one
panel (or row of panels) per task; a series keeps its colour (its method's) and line style (its
run's) in every figure. The statistics figures are drawn the way rliable draws them
(plot_interval_estimates, plot_probability_of_improvement): one horizontal interval per method
or pair, a tick at the point estimate. matplotlib is imported only here, and only when a figure
is drawn.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd

from pggbench.report.load import Dataset
from pggbench.report.tables import interval_columns
from pggbench.stats import reported_statistics

# Okabe-Ito: distinguishable with the common colour-vision deficiencies. One fixed colour per
# method, so a method looks the same in every figure and every report.
METHOD_COLOURS = {
    "ddpg": "#D55E00",
    "her": "#0072B2",
    "pgg": "#009E73",
    "pgg-noher": "#CC79A7",
    "hgg": "#E69F00",
    "mega": "#56B4E9",
}
SPARE_COLOURS = ("#E69F00", "#56B4E9", "#000000", "#F0E442")
RUN_LINESTYLES = ("-", "--", ":", "-.")  # the runs of a side-by-side report
# figures/<name>.png|svg|pdf, in the order the report shows them
FIGURES = ("distance_steps", "success", "intervals", "improvement", "pursued_goals", "exploration")
FORMATS = ("png", "svg", "pdf")


def series_styles(data: Dataset) -> dict[str, tuple[str, str]]:
    """(colour, line style) per series: the colour is the method's; the line style is the run's
    where a method appears in several runs (before and after a change), else solid."""
    spare = iter(SPARE_COLOURS * 4)
    colours = dict(METHOD_COLOURS)
    runs = [r.id for r in data.runs]
    methods = list(data.series_method.values())
    styles: dict[str, tuple[str, str]] = {}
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


def _panels(n: int, width: float = 6.0, height: float = 3.9, cols: int | None = None):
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


def _x_axis(data: Dataset, task: str, in_task: pd.DataFrame) -> tuple[pd.DataFrame, str, str]:
    """The task's curves with the column its figures draw against, that column and its label:
    episodes for a task trained in the authors' loop (their plots count episodes), else env
    steps."""
    length = data.episode_length(task)
    if length is None:
        return in_task, "env_steps", "env steps"
    return in_task.assign(episodes=in_task["env_steps"] / length), "episodes", "episodes"


def _epoch_axis(ax, frame: pd.DataFrame, x: str = "env_steps") -> None:
    """A top axis in epochs, where every series of the panel has the same x per epoch (the
    evaluation before training, epoch 0, aside)."""
    from matplotlib.ticker import MaxNLocator

    frame = frame[frame["epoch"] > 0]
    per_epoch = frame[x] / frame["epoch"]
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
        ax.plot(
            x[fewer],
            mean[fewer],
            "o",
            color=colour,
            markerfacecolor="white",
            markersize=4,
            linestyle="none",
        )


def _with_unit(label: str, unit: str) -> str:
    return f"{label} ({unit})" if unit else label


def _threshold_lines(ax, thresholds: list[float], unit: str = "") -> None:
    for t in thresholds:
        ax.axhline(t, color="0.3", linestyle=(0, (4, 3)), linewidth=1.0, zorder=1)
        ax.annotate(
            f"threshold {t:g}" + (f" {unit}" if unit else ""),
            (0.01, t),
            xycoords=("axes fraction", "data"),
            xytext=(0, 2),
            textcoords="offset points",
            fontsize=8,
            color="0.3",
        )


def _series_curves(
    ax,
    data: Dataset,
    task: str,
    in_task: pd.DataFrame,
    styles: dict[str, tuple[str, str]],
    x: str,
    metric: str,
    band: bool = True,
) -> None:
    """One curve per series of the task: the metric's mean over seeds (and its +-std band)."""
    for s in data.series_of(task):
        c = in_task[in_task["series"] == s]
        if len(c):
            _curve(
                ax,
                c[x],
                c[f"{metric}_mean"],
                c[f"{metric}_std"],
                c["n"],
                *styles[s],
                _n_label(s, c["n"]),
                band=band,
            )


# -- the figures ----------------------------------------------------------------------------------


def figure_distance(data: Dataset, curves: pd.DataFrame, alone: bool = False):
    """Paper Fig. 3 style: per task, each series' mean final distance over seeds with a +-std
    band and the threshold line, against env steps (epochs on the top axis). alone: the one
    figure of its row (no success figure beside it), so one task's panel is drawn twice as wide
    to fill the row at the same type size."""
    from matplotlib.ticker import FuncFormatter

    styles = series_styles(data)
    wide = alone and len(data.tasks) == 1
    figure, axes = _panels(
        len(data.tasks), width=12.0 if wide else 6.0, height=3.8 if wide else 3.9
    )
    for ax, task in zip(axes.flat, data.tasks):
        in_task = curves[curves["task"] == task]
        unit = data.unit(task)
        in_task, x, x_label = _x_axis(data, task, in_task)
        _series_curves(ax, data, task, in_task, styles, x, "final_distance")
        _threshold_lines(ax, data.thresholds(task), unit)
        ax.set_title(task)
        ax.set_ylabel(_with_unit("final distance to target", unit) + ", mean ± std")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.set_xlabel(x_label)
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
        _epoch_axis(ax, in_task, x)
    return figure


def success_is_informative(curves: pd.DataFrame) -> bool:
    """Whether a success-rate figure shows anything: some series had an evaluation episode end
    below the threshold (otherwise every curve is flat at 0)."""
    return bool(len(curves)) and bool((curves["success_rate_mean"] > 0).any())


def figure_success(data: Dataset, curves: pd.DataFrame):
    """Per task, each series' success rate (mean over seeds) against env steps."""
    from matplotlib.ticker import FuncFormatter

    styles = series_styles(data)
    figure, axes = _panels(len(data.tasks))
    for ax, task in zip(axes.flat, data.tasks):
        in_task = curves[curves["task"] == task]
        in_task, x, x_label = _x_axis(data, task, in_task)
        # no band: a seed's success rate is mostly 0 or 1, the std says little more
        _series_curves(ax, data, task, in_task, styles, x, "success_rate", band=False)
        ax.set_title(task)
        ax.set_ylabel("success rate, mean over seeds")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel(x_label)
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
        _epoch_axis(ax, in_task, x)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return figure


def _decorate(ax) -> None:
    """rliable's _decorate_axis: no top or right spine, the others set off from the data."""
    for side in ("top", "right", "left"):
        ax.spines[side].set_visible(False)
    ax.spines["bottom"].set_position(("outward", 5))
    ax.tick_params(axis="y", length=0)
    ax.grid(True, axis="x", alpha=0.25)


def _interval(ax, y: float, low: float, high: float, point: float, colour: str, few: bool) -> None:
    """One of rliable's intervals: a bar from low to high, a tick at the point estimate; hatched
    and paler where too few seeds stand behind it to mean much."""
    height = 0.6
    if np.isfinite(low) and np.isfinite(high):
        ax.barh(
            y,
            width=max(high - low, 0.0),
            left=low,
            height=height,
            color=colour,
            alpha=0.35 if few else 0.75,
            hatch="///" if few else None,
            edgecolor=colour if few else "none",
            linewidth=0,
        )
    if np.isfinite(point):
        ax.vlines(
            point, y - 7.5 * height / 16, y + 6 * height / 16, color="k", alpha=0.7, linewidth=1.6
        )


def _log_if_spread(ax, values: list[float]) -> bool:
    """A log x axis where the estimates span more than a factor of 10 (a method far from the
    target beside methods near it), so every interval stays visible; True if so."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    finite = [v for v in values if np.isfinite(v)]
    if finite and min(finite) > 0 and max(finite) / min(finite) > 10:
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 3.0)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        return True
    return False


def figure_intervals(data: Dataset, summary: pd.DataFrame):
    """Per task, rliable's interval estimates of the final distance at each series' final epoch:
    each reported statistic (the mean, the IQM) with its 95% bootstrap CI, a panel each, one
    row per series."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    styles = series_styles(data)
    panels = [
        (s.label[:1].upper() + s.label[1:], interval_columns("final_distance", s))
        for s in reported_statistics()
    ]
    tasks = [t for t in data.tasks if (summary.loc[summary["task"] == t, "n"] > 0).any()]
    counts = [int((summary.loc[summary["task"] == t, "n"] > 0).sum()) for t in tasks]
    heights = [0.42 * c + 1.1 for c in counts]
    figure = Figure(figsize=(3.2 * len(panels), sum(heights)), layout="constrained")
    axes = figure.subplots(
        len(tasks), len(panels), squeeze=False, gridspec_kw={"height_ratios": heights}
    )
    for row, task in enumerate(tasks):
        rows = summary[(summary["task"] == task) & (summary["n"] > 0)].reset_index(drop=True)
        unit = data.unit(task)
        for col, (name, (point, low, high)) in enumerate(panels):
            ax = axes[row, col]
            for i, r in rows.iterrows():
                y = len(rows) - 1 - i  # the first series on top, as in the tables
                _interval(
                    ax,
                    y,
                    r[low],
                    r[high],
                    r[point],
                    styles[r["series"]][0],
                    few=r["n"] < 3,
                )
                if not np.isfinite(r[low]):
                    ax.annotate(
                        "no CI",
                        (r[point], y),
                        xytext=(-5, -3),
                        ha="right",
                        textcoords="offset points",
                        fontsize=7,
                        color="0.35",
                    )
            ax.set_yticks(range(len(rows)))
            ax.set_yticklabels(
                [f"{s} (n={n})" for s, n in zip(rows["series"][::-1], rows["n"][::-1])]
                if col == 0
                else []
            )
            ax.set_ylim(-0.6, len(rows) - 0.4)
            values = [*rows[point], *rows[low], *rows[high]]
            log = _log_if_spread(ax, values)
            if not log:
                ax.xaxis.set_major_locator(MaxNLocator(4))
            for t in data.thresholds(task):
                ax.axvline(t, color="0.3", linestyle=(0, (4, 3)), linewidth=0.9, zorder=0)
            _decorate(ax)
            ax.set_title(name if len(tasks) == 1 else f"{task}: {name}", fontsize=10)
            ax.set_xlabel(
                _with_unit("final distance", unit) + (", log scale" if log else ""), fontsize=9
            )
    return figure


def figure_improvement(data: Dataset, comparisons: pd.DataFrame):
    """Per task, rliable's probability of improvement: per pair of series (a row: X on the
    left, Y on the right), P(X better than Y) with its 95% bootstrap CI on the final distance
    (left panel) and on the AUC (right panel), 0.5 (no difference) dashed."""
    from matplotlib.figure import Figure
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    styles = series_styles(data)
    tasks = [t for t in data.tasks if (comparisons["task"] == t).any()]
    pairs = {
        t: comparisons[
            (comparisons["task"] == t) & (comparisons["metric"] == "final_distance")
        ].reset_index(drop=True)
        for t in tasks
    }
    heights = [0.42 * len(pairs[t]) + 1.1 for t in tasks]
    figure = Figure(figsize=(6.4, sum(heights)), layout="constrained")
    layout = figure.get_layout_engine()
    assert isinstance(layout, ConstrainedLayoutEngine)
    layout.set(wspace=0.1)  # the panels' 1 and 0 ticks apart
    axes = figure.subplots(len(tasks), 2, squeeze=False, gridspec_kw={"height_ratios": heights})
    for row, task in enumerate(tasks):
        rows = pairs[task]
        for col, metric in enumerate(("final_distance", "auc")):
            ax = axes[row, col]
            in_metric = comparisons[
                (comparisons["task"] == task) & (comparisons["metric"] == metric)
            ]
            for i, r in rows.iterrows():
                match = in_metric[(in_metric["a"] == r["a"]) & (in_metric["b"] == r["b"])]
                if not len(match):
                    continue
                m = match.iloc[0]
                _interval(
                    ax,
                    len(rows) - 1 - i,
                    m["p_a_better_ci_low"],
                    m["p_a_better_ci_high"],
                    m["p_a_better"],
                    styles[r["a"]][0],
                    few=min(m["n_a"], m["n_b"]) < 3,
                )
            ax.axvline(0.5, color="k", linestyle="--", linewidth=0.9, alpha=0.4, zorder=0)
            ax.set_xlim(0, 1)
            ax.set_xticks([0, 0.25, 0.5, 0.75, 1])
            ax.set_xticklabels(["0", "", "0.5", "", "1"])
            ax.set_ylim(-0.6, len(rows) - 0.4)
            ax.set_yticks(range(len(rows)))
            ax.set_yticklabels(
                [f"{a} (n={n})" for a, n in zip(rows["a"][::-1], rows["n_a"][::-1])]
                if col == 0
                else []
            )
            if col == 1:  # Y on the right, as rliable labels a pair
                right = ax.twinx()
                right.set_ylim(ax.get_ylim())
                right.set_yticks(range(len(rows)))
                right.set_yticklabels(
                    [f"{b} (n={n})" for b, n in zip(rows["b"][::-1], rows["n_b"][::-1])]
                )
                right.tick_params(axis="y", length=0)
                for side in ("top", "right", "left", "bottom"):
                    right.spines[side].set_visible(False)
            _decorate(ax)
            what = "final distance" if metric == "final_distance" else "AUC"
            ax.set_title(what if len(tasks) == 1 else f"{task}: {what}", fontsize=10)
            ax.set_xlabel("P(X better than Y)", fontsize=9)
    return figure


def _finish_pair(left, right, thresholds: list[float], unit: str, x_label: str) -> None:
    """The two panels of a task's row side by side: one y scale from 0, thresholds, the x axis."""
    from matplotlib.ticker import FuncFormatter

    right.sharey(left)
    for ax in (left, right):
        _threshold_lines(ax, thresholds, unit)
        ax.set_ylim(bottom=0)
        ax.set_xlabel(x_label)
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")


def figure_pursued(data: Dataset, goals: pd.DataFrame, curves: pd.DataFrame):
    """Per task with goal-choosing series: left, the pursued goal's distance to the target (per
    cycle, or per epoch where only metrics.csv has it); right, the evaluation final distance."""

    tasks = [t for t in data.tasks if (goals["task"] == t).any()]
    styles = series_styles(data)
    figure, axes = _panels(2 * len(tasks), cols=2)
    for row, task in enumerate(tasks):
        left, right = axes[row]
        unit = data.unit(task)
        in_task, x, x_label = _x_axis(data, task, goals[goals["task"] == task])
        evaluated = _x_axis(data, task, curves[curves["task"] == task])[0]
        series = [s for s in data.series_of(task) if (in_task["series"] == s).any()]
        for s in series:
            g = in_task[in_task["series"] == s]
            # per source: per-cycle and per-epoch points of one series are separate curves
            for i, (_, part) in enumerate(g.groupby("source", sort=False)):
                _curve(
                    left,
                    part[x],
                    part["pursued_goal_distance_mean"],
                    part["pursued_goal_distance_std"],
                    part["n"],
                    *styles[s],
                    _n_label(s, g["n"]) if i == 0 else "_nolegend_",
                )
            c = evaluated[evaluated["series"] == s]
            _curve(
                right,
                c[x],
                c["final_distance_mean"],
                c["final_distance_std"],
                c["n"],
                *styles[s],
                _n_label(s, c["n"]),
            )
        left.set_title(f"{task}: the goal pursued", fontsize=10)
        right.set_title(f"{task}: evaluation (original target)", fontsize=10)
        left.set_ylabel(_with_unit("pursued goal's distance to target", unit))
        right.set_ylabel(_with_unit("final distance to target", unit))
        _finish_pair(left, right, data.thresholds(task), unit, x_label)
    return figure


def explored(curves: pd.DataFrame) -> bool:
    """Whether some series recorded its training episodes' final distance (train_final_distance:
    every run since the metrics.csv column was added; not files written by hand without it)."""
    return bool(curves["train_final_distance_mean"].notna().any())


def figure_exploration(data: Dataset, curves: pd.DataFrame):
    """Per task: left, where exploration took the object (the final distance of each epoch's
    training episodes, exploring and pursuing the goal the method chose, to the original target);
    right, where the deterministic policy takes it (the evaluation final distance). One y scale
    for both, so the gap between them reads as a height."""

    tasks = [
        t
        for t in data.tasks
        if curves.loc[curves["task"] == t, "train_final_distance_mean"].notna().any()
    ]
    styles = series_styles(data)
    figure, axes = _panels(2 * len(tasks), cols=2)
    for row, task in enumerate(tasks):
        left, right = axes[row]
        unit = data.unit(task)
        in_task, x, x_label = _x_axis(data, task, curves[curves["task"] == task])
        trained = in_task.dropna(subset=["train_final_distance_mean"])  # epoch 0 has none
        _series_curves(left, data, task, trained, styles, x, "train_final_distance")
        _series_curves(right, data, task, in_task, styles, x, "final_distance")
        left.set_title(f"{task}: training episodes (exploring)", fontsize=10)
        right.set_title(f"{task}: evaluation (deterministic)", fontsize=10)
        left.set_ylabel(_with_unit("final distance to target", unit) + ", mean ± std")
        _finish_pair(left, right, data.thresholds(task), unit, x_label)
    return figure


# -- bytes ----------------------------------------------------------------------------------------


def figure_bytes(figure) -> dict[str, bytes]:
    """The PNG, SVG and PDF bytes of figure (no dates inside: the same runs give the same
    bytes; PDF fonts embedded as TrueType, so LaTeX and text selection read them)."""
    import matplotlib

    metadata = {
        "png": {"Software": None},
        "svg": {"Date": None},
        "pdf": {"CreationDate": None, "ModDate": None},
    }
    out = {}
    with matplotlib.rc_context(
        {"svg.hashsalt": "pggbench", "svg.fonttype": "path", "pdf.fonttype": 42}
    ):
        for kind in FORMATS:
            buffer = io.BytesIO()
            figure.savefig(buffer, format=kind, dpi=130, metadata=metadata[kind])
            out[kind] = buffer.getvalue()
            # the layout is in inches, the same for every format: solve it once
            figure.set_layout_engine("none")
    return out


def report_figures(
    data: Dataset,
    curves: pd.DataFrame,
    goals: pd.DataFrame,
    summary: pd.DataFrame,
    comparisons: pd.DataFrame,
) -> dict[str, dict[str, bytes]]:
    """The bytes of each figure of FIGURES that has something to show, in that order: success
    where some evaluation episode succeeded, intervals where a series has a finished epoch,
    improvement where a task has two series to compare, pursued_goals where a series recorded
    goals of its own choice, exploration where a series recorded its training episodes' final
    distance. Each figure is drawn and turned into bytes before the next."""
    succeeded = success_is_informative(curves)
    makers = {
        "distance_steps": lambda: figure_distance(data, curves, alone=not succeeded),
        "success": lambda: figure_success(data, curves),
        "intervals": lambda: figure_intervals(data, summary),
        "improvement": lambda: figure_improvement(data, comparisons),
        "pursued_goals": lambda: figure_pursued(data, goals, curves),
        "exploration": lambda: figure_exploration(data, curves),
    }
    shown = {
        "distance_steps": True,
        "success": succeeded,
        "intervals": bool((summary["n"] > 0).any()) if len(summary) else False,
        "improvement": bool(len(comparisons)),
        "pursued_goals": bool(len(goals)),
        "exploration": explored(curves),
    }
    return {name: figure_bytes(makers[name]()) for name in FIGURES if shown[name]}
