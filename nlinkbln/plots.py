"""Figures from results. Every function takes results and returns a matplotlib Figure; none
shows a window or runs a simulation.

Sizes suit a printed column (3.5 in wide per panel column, 8-9 pt text). The panel figures take
``layout="constrained"`` (the default: matplotlib sizes the margins, drawing the text three times)
or ``layout="fixed"`` (margins of fixed inches, the text drawn once: the command line's figures,
about twice as fast to save).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .result import SimulationResult

__all__ = ["plot_error", "plot_joint_limit", "plot_torque", "plot_tracking", "plot_weight_norms"]

_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")
_STYLE = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "lines.linewidth": 1.0,
}


def _styled(func):  # noqa: ANN001, ANN202
    """Run a plot function inside the package's rc style (column-width text sizes)."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        import matplotlib

        with matplotlib.rc_context(_STYLE):
            return func(*args, **kwargs)

    return wrapper


#: The fixed layout's margins [in]: left (the y tick labels and label), right, top (with a title:
#: ``title``), bottom (the x tick labels and label), the gap between panels, a legend row.
FIXED_MARGINS = {"left": 0.74, "right": 0.12, "top": 0.1, "title": 0.3, "bottom": 0.42, "gap": 0.12, "row": 0.17}
LAYOUTS = ("constrained", "fixed")


def _figure(rows: int, title: str | None, width: float = 3.5, height: float = 1.5, layout: str = "constrained"):  # noqa: ANN202
    from matplotlib.figure import Figure

    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    fig = Figure(figsize=(width, 0.9 + height * rows), layout="constrained" if layout == "constrained" else None)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    if title:  # the fixed layout: its top 0.05 in below the figure's edge, in the top margin
        fig.suptitle(title, fontsize=8, **({} if layout == "constrained" else {"y": 1 - 0.05 / fig.get_figheight()}))
    return fig, axes


def _legend(fig, ax) -> None:  # noqa: ANN001
    """One legend below the panels, with as many columns as fit the figure's width (and, in the
    fixed layout, the margins that make room for it)."""
    handles, labels = ax.get_legend_handles_labels()
    fixed = fig.get_layout_engine() is None
    rows = 0
    if handles:
        width_chars = fig.get_figwidth() * 72 / 7 * 1.6  # 7 pt text, ~0.6 em per character
        ncol = max(1, min(len(handles), int(width_chars // (max(len(lab) for lab in labels) + 6))))
        rows = -(-len(handles) // ncol)
        if fixed:
            fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=ncol, frameon=False)
        else:
            fig.legend(handles, labels, loc="outside lower center", ncol=ncol, frameon=False)
    if fixed:
        _fixed_margins(fig, rows)


def _fixed_margins(fig, legend_rows: int) -> None:  # noqa: ANN001
    """The fixed layout: :data:`FIXED_MARGINS` in inches, whatever the figure's size."""
    m = FIXED_MARGINS
    w, h = fig.get_size_inches()
    top = m["title"] if getattr(fig, "_suptitle", None) is not None else m["top"]
    bottom = m["bottom"] + legend_rows * m["row"]
    panels = len(fig.axes)  # the panels (an inset is its panel's child, not the figure's)
    panel = max((h - top - bottom - m["gap"] * (panels - 1)) / max(panels, 1), 0.1)
    fig.subplots_adjust(
        left=m["left"] / w, right=1 - m["right"] / w, top=1 - top / h, bottom=bottom / h, hspace=m["gap"] / panel
    )


def _colour(label: str, k: int) -> str:
    """The same colour for a controller in every figure."""
    for key, c in (
        ("model-based", _COLOURS[0]),
        ("state-feedback", _COLOURS[1]),
        ("output-feedback", _COLOURS[2]),
        ("pd", _COLOURS[3]),
    ):
        if label.startswith(key):
            return c
    return _COLOURS[k % len(_COLOURS)]


def _labels(results: Sequence[SimulationResult], labels: Sequence[str] | None) -> list[str]:
    if labels is not None:
        if len(labels) != len(results):
            raise ValueError(f"got {len(labels)} labels for {len(results)} results")
        return list(labels)
    return [
        r.config.get("label") or r.config.get("controller", {}).get("type", f"run {i}") for i, r in enumerate(results)
    ]


def _unit(results: Sequence[SimulationResult], j: int) -> str:
    kinds = results[0].config.get("joint_kinds")
    return "m" if kinds and kinds[j] == "prismatic" else "rad"


def _joint_name(r: SimulationResult, j: int) -> str:
    return r.joint_names[j] if j < len(r.joint_names) else f"joint {j + 1}"


def _inset(ax, title: str, *, indicate: bool = True):  # noqa: ANN001, ANN202
    """An inset in the upper right of ``ax`` (with the zoomed region marked)."""
    from matplotlib.ticker import MaxNLocator

    ins = ax.inset_axes((0.6, 0.56, 0.38, 0.4))
    ins.tick_params(labelsize=5)
    ins.xaxis.set_major_locator(MaxNLocator(3))
    ins.yaxis.set_major_locator(MaxNLocator(3))
    ins.set_title(title, fontsize=5, pad=1)
    if indicate:
        ax.indicate_inset_zoom(ins, edgecolor="0.4", alpha=0.6)
    return ins


def _zoom_window(r: SimulationResult) -> tuple[float, float]:
    """A window around the slowest point of q_d (away from the ends), where the band shows."""
    t1 = float(r.t[-1])
    half = min(0.5, max(0.05 * t1, 0.05))
    inner = (r.t > r.t[0] + half) & (r.t < t1 - half)
    if not np.any(inner):
        return (float(r.t[0]), t1)
    speed = np.abs(r.dqd[inner]).sum(axis=1)
    mid = float(r.t[inner][np.argmin(speed)])
    return (mid - half, mid + half)


def _draw_tracking(a, results: Sequence[SimulationResult], labels: list[str], j: int) -> None:  # noqa: ANN001
    r0 = results[0]
    ka, kb = r0.bounds()
    a.fill_between(
        r0.t,
        r0.qd[:, j] - ka[:, j],
        r0.qd[:, j] + kb[:, j],
        color="0.85",
        lw=0,
        label="q_d - k_a .. q_d + k_b" if r0.ka is not None else f"q_d +- b (b = {r0.bound[j]:g})",
    )
    a.plot(r0.t, r0.qd[:, j], "k--", lw=0.8, label="q_d")
    for k, r in enumerate(results):
        a.plot(r.t, r.q[:, j], color=_colour(labels[k], k), label=labels[k])


def _draw_errors(
    a, results: Sequence[SimulationResult], labels: list[str], j: int, *, bound: bool, lw: float = 1.0
) -> None:  # noqa: ANN001
    for k, r in enumerate(results):
        a.plot(r.t, r.e1[:, j], color=_colour(labels[k], k), label=labels[k], lw=lw)
    if bound:
        r0 = results[0]
        if r0.ka is not None:  # a time-varying barrier: its bounds over time
            rho = r0.config.get("controller", {}).get("barrier", {}).get("type") == "PrescribedBarrier"
            a.plot(r0.t, r0.kb[:, j], color="k", ls="--", lw=0.8, label="+-rho(t)" if rho else "-k_a, k_b")
            a.plot(r0.t, -r0.ka[:, j], color="k", ls="--", lw=0.8)
        else:
            b = r0.bound[j]
            a.axhline(b, color="k", ls="--", lw=0.8, label="+-b")
            a.axhline(-b, color="k", ls="--", lw=0.8)


@_styled
def plot_tracking(
    results: Sequence[SimulationResult],
    labels: Sequence[str] | None = None,
    *,
    title: str | None = None,
    inset: bool = True,
    layout: str = "constrained",
):  # noqa: ANN201
    """q_i(t) of each result against q_d,i(t), with the band q_d +- b, one panel per joint.

    The curves lie on top of each other at full scale, so an inset zooms in on a window
    around the slowest point of q_d, where the band and the errors are visible.

    ``layout``: "constrained" or "fixed" (the module's docstring).
    """
    labels = _labels(results, labels)
    r0 = results[0]
    fig, axes = _figure(r0.n, title, layout=layout)
    w0, w1 = _zoom_window(r0)
    sel = (r0.t >= w0) & (r0.t <= w1)
    for j, ax in enumerate(axes):
        _draw_tracking(ax, results, labels, j)
        if inset:
            ins = _inset(ax, f"zoom: t in [{w0:.3g}, {w1:.3g}] s")
            _draw_tracking(ins, results, labels, j)
            lo = min(
                min(r.q[(r.t >= w0) & (r.t <= w1), j].min() for r in results), (r0.qd[sel, j] - 1.3 * r0.bound[j]).min()
            )
            hi = max(
                max(r.q[(r.t >= w0) & (r.t <= w1), j].max() for r in results), (r0.qd[sel, j] + 1.3 * r0.bound[j]).max()
            )
            ins.set_xlim(w0, w1)
            ins.set_ylim(lo, hi)
        ax.set_ylabel(f"{_joint_name(r0, j)} [{_unit(results, j)}]")
    _legend(fig, axes[0])
    axes[-1].set_xlabel("t [s]")
    return fig


@_styled
def plot_error(
    results: Sequence[SimulationResult],
    labels: Sequence[str] | None = None,
    *,
    title: str | None = None,
    inset: bool = True,
    layout: str = "constrained",
):  # noqa: ANN201
    """Tracking errors e1_i(t) with the bound +-b_i (or -k_a,i(t), k_b,i(t) of a time-varying
    barrier, the scale set by their closest approach), one panel per joint.

    When the errors are much smaller than b, an inset shows them at their own scale.

    ``layout``: "constrained" or "fixed" (the module's docstring).
    """
    labels = _labels(results, labels)
    r0 = results[0]
    fig, axes = _figure(r0.n, title, layout=layout)
    ka, kb = r0.bounds()
    for j, ax in enumerate(axes):
        b = min(float(ka[:, j].min()), float(kb[:, j].min())) if r0.ka is not None else r0.bound[j]
        _draw_errors(ax, results, labels, j, bound=True)
        emax = max(float(np.abs(r.e1[:, j]).max()) for r in results)
        top = max(1.2 * b, 1.1 * emax)
        ax.set_ylim(-top, top)
        if inset and emax < 0.3 * b:
            ins = _inset(ax, f"to scale: +-{emax:.2g}", indicate=False)
            _draw_errors(ins, results, labels, j, bound=False, lw=0.6)
            ins.set_xlim(float(r0.t[0]), float(r0.t[-1]))
            ins.set_ylim(-1.1 * emax, 1.1 * emax)
        ax.set_ylabel(f"e1 {_joint_name(r0, j)} [{_unit(results, j)}]")
    _legend(fig, axes[0])
    axes[-1].set_xlabel("t [s]")
    return fig


@_styled
def plot_torque(
    results: Sequence[SimulationResult],
    labels: Sequence[str] | None = None,
    *,
    title: str | None = None,
    after_deadzone: bool = False,
    layout: str = "constrained",
):  # noqa: ANN201
    """Commanded torques tau_i(t) (or D(tau) with ``after_deadzone``), one panel per joint.

    ``layout``: "constrained" or "fixed" (the module's docstring).
    """
    labels = _labels(results, labels)
    r0 = results[0]
    fig, axes = _figure(r0.n, title, layout=layout)
    for j, ax in enumerate(axes):
        for k, r in enumerate(results):
            y = r.dtau[:, j] if after_deadzone else r.tau[:, j]
            ax.plot(r.t, y, color=_colour(labels[k], k), label=labels[k], lw=0.7)
        unit = "N" if _unit(results, j) == "m" else "N m"
        ax.set_ylabel(f"{'D(tau)' if after_deadzone else 'tau'} {_joint_name(r0, j)} [{unit}]")
    _legend(fig, axes[0])
    axes[-1].set_xlabel("t [s]")
    return fig


@_styled
def plot_weight_norms(
    results: Sequence[SimulationResult],
    labels: Sequence[str] | None = None,
    *,
    title: str | None = None,
    layout: str = "constrained",
):  # noqa: ANN201
    """Frobenius norms of the weights, one panel per part of z marked as weights (the networks' W,
    W_tau; a Law's own), labelled by the part's name and what it estimates when the part says.

    ``layout``: "constrained" or "fixed" (the module's docstring).
    """
    with_nets = [(r, lab) for r, lab in zip(results, _labels(results, labels), strict=True) if r.weight_names]
    names: list[str] = []
    notes: dict[str, str] = {}
    for r, _ in with_nets:
        names.extend(n for n in r.weight_names if n not in names)
        for name, note in zip(r.weight_names, r.weight_labels, strict=False):
            notes.setdefault(name, note)
    fig, axes = _figure(max(1, len(names)), title, layout=layout)
    for j, name in enumerate(names):
        ax = axes[j]
        for k, (r, lab) in enumerate(with_nets):
            if name in r.weight_names:
                ax.plot(r.t, r.weight_norms[:, r.weight_names.index(name)], color=_colour(lab, k), label=lab)
        ax.set_ylabel(f"||{name}||" + (f" ({notes[name]})" if notes.get(name) else ""))
    if not names:
        axes[0].text(0.5, 0.5, "no network weights", ha="center", va="center", transform=axes[0].transAxes)
    _legend(fig, axes[0])  # no handles without names: the fixed layout's margins only
    axes[-1].set_xlabel("t [s]")
    return fig


def closest_to_limit(r: SimulationResult) -> tuple[int, float]:
    """(joint, t): the joint whose q came closest to a finite limit of its range (relative to the
    range) and when, from the result's limits (``config.controller.barrier``)."""
    lo, hi = _limits(r)
    span = np.where(np.isfinite(hi - lo), hi - lo, np.inf)
    with np.errstate(invalid="ignore"):
        gap = np.minimum(r.q - lo, hi - r.q) / span
    gap = np.where(np.isfinite(gap), gap, np.inf)
    k, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
    return int(j), float(r.t[k])


def _limits(r: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
    limits = r.joint_limits()
    if limits is None:
        raise ValueError("the result has no joint limits (it was not run with --bound joint-limits)")
    return limits


@_styled
def plot_joint_limit(
    results: SimulationResult | Sequence[SimulationResult],
    labels: Sequence[str] | None = None,
    *,
    joint: int | None = None,
    title: str | None = None,
    window: float | None = None,
):  # noqa: ANN201
    """A joint riding its limit, in the style of Fig. 6: q, q_d and the joint's range over the run
    (top), and around the closest approach the distance of q and of q_d to the limit (bottom, to
    scale; q_d's distance is the moving bound k_b, or k_a on the lower side, unless it is intersected
    with b, when k is drawn too). The first result must come from ``--bound joint-limits`` (its
    limits are drawn); others (e.g. the same run with the default bound) are overlaid.

    Args:
        joint: The joint's index (default: the one the first result brought closest to a limit).
        window: The bottom panel's width [s] (default a fifth of the run).

    Raises:
        ValueError: The first result has no joint limits.
    """
    from matplotlib.figure import Figure

    results = [results] if isinstance(results, SimulationResult) else list(results)
    labels = _labels(results, labels)
    r = results[0]
    lo, hi = _limits(r)
    if joint is None:
        j, t_hit = closest_to_limit(r)
    else:
        j = int(joint)
        t_hit = float(r.t[np.argmin(np.minimum(r.q[:, j] - lo[j], hi[j] - r.q[:, j]))])
    ka, kb = r.bounds()
    upper_side = (hi[j] - r.q[:, j]).min() <= (r.q[:, j] - lo[j]).min()
    fig = Figure(figsize=(3.5, 0.9 + 2 * 1.7), layout="constrained")
    a, b = fig.subplots(2, 1, squeeze=True)
    fig.suptitle(title or f"{_joint_name(r, j)} against its {'upper' if upper_side else 'lower'} limit", fontsize=8)
    for v, name in ((lo[j], "lower"), (hi[j], "upper")):
        if np.isfinite(v):
            a.axhline(
                v,
                color="0.25",
                ls="-.",
                lw=1.0,
                label="the limits" if name == "lower" or not np.isfinite(lo[j]) else None,
            )
    a.plot(r.t, r.qd[:, j], "k--", lw=0.8, label="q_d")
    for k, rk in enumerate(results):
        a.plot(rk.t, rk.q[:, j], color=_colour(labels[k], k), label=labels[k], lw=0.9)
    a.set_ylabel(f"{_joint_name(r, j)} [{_unit([r], j)}]")
    a.set_xlabel("t [s]")
    half = 0.5 * (window or 0.2 * float(r.t[-1] - r.t[0]))
    sel = (r.t >= t_hit - half) & (r.t <= t_hit + half)
    lim = hi[j] if upper_side else lo[j]
    sign = 1.0 if upper_side else -1.0
    bound = (kb if upper_side else ka)[:, j]
    dist_d = sign * (lim - r.qd[:, j])
    b.plot(r.t[sel], dist_d[sel], "k--", lw=0.8, label="q_d")
    if np.abs(bound - dist_d).max() > 1e-12 * max(1.0, float(np.abs(dist_d).max())):
        b.plot(r.t[sel], bound[sel], color="0.5", lw=0.8, label="k_b" if upper_side else "k_a")
    tops = [float(dist_d[sel].max())]
    for k, rk in enumerate(results):
        sk = (rk.t >= t_hit - half) & (rk.t <= t_hit + half)
        d = sign * (lim - rk.q[sk, j])
        b.plot(rk.t[sk], d, color=_colour(labels[k], k), label=labels[k], lw=0.9)
        tops.append(float(d.max()))
    b.axhline(0.0, color="0.25", ls="-.", lw=1.0)
    b.set_ylabel(f"distance to the {'upper' if upper_side else 'lower'} limit [{_unit([r], j)}]", fontsize=7)
    b.set_xlim(float(r.t[sel][0]), float(r.t[sel][-1]))
    bottom = min(0.0, *(float((sign * (lim - rk.q[(rk.t >= t_hit - half) & (rk.t <= t_hit + half), j])).min())
                        for rk in results))  # fmt: skip
    top = max(tops)
    b.set_ylim(bottom - 0.05 * (top - bottom), top * 0.5 if top > 0 else 1e-3)
    b.set_xlabel("t [s]")
    _legend(fig, a)
    return fig
