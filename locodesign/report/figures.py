"""Matplotlib figures of evaluations (the paper's Figs. 2-7 and more).

Every ``draw_*`` function takes evaluations and returns a matplotlib Figure (made without
pyplot, so no backend is switched: a notebook shows it inline); every ``*_figure`` saves one to
a path and returns the path.  Nothing here solves anything.  Design names
go through :func:`~locodesign.report.text.plot_label` (no mathtext, one line),
and data through :func:`_shown` (an unstable response overflows: what cannot
be drawn is left out rather than breaking the axes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .text import plot_label


PLOT_LIMIT = 1e100   # |y| beyond which a sample is not drawn (an overflowing unstable response)


def _shown(y) -> np.ndarray:
    """``y`` with non-finite and absurd samples as nan, which matplotlib skips."""
    y = np.asarray(y, dtype=float)
    return np.where(np.isfinite(y) & (np.abs(y) < PLOT_LIMIT), y, np.nan)


def _figure(rows: int, cols: int, figsize, **kw):
    """A figure and its axes, made without pyplot: no GUI backend is chosen, nothing stays in
    pyplot's registry (a library must not switch a notebook's backend), and a notebook shows the
    returned figure inline."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(rows, cols, **kw)


def _save(fig, path) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight", metadata={"Software": None})
    return path


BASELINE = "open loop (no control)"


def colors(evaluations) -> dict[str, tuple]:
    """One colour per design, the same in every figure of a report; the open loop is black."""
    from matplotlib import colormaps

    palette = colormaps["tab10" if len(evaluations) <= 10 else "tab20"].colors
    out, i = {}, 0
    for ev in evaluations:
        if ev.method == "open-loop":
            out[ev.name] = (0.0, 0.0, 0.0)
        else:
            out[ev.name] = palette[i % len(palette)]
            i += 1
    return out


def label(ev) -> str:
    """A design's legend entry: its name (the baseline open loop says it is one)."""
    return BASELINE if ev.design is None or (ev.method == "open-loop" and ev.name == "open-loop") \
        else plot_label(ev.name)


def _legend_outside(ax, **kw):
    """The legend right of the axes, where it can cover no curve and no pole."""
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    if unique:
        ax.legend(unique.values(), unique.keys(), loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
                  borderaxespad=0.0, **kw)


def _s_axes(ax, title=None):
    """Axes and labels of an s-plane plot."""
    ax.axvline(0, color="k", lw=0.5)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("Re s (1/s)")
    ax.set_ylabel("Im s (rad/s)")
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)


def _plot_forces(ax, x, F, color, ev, labels=None):
    """Every powered unit's force against ``x`` (time or position): the first solid, the others
    dashed apart; an MPC's moves as the steps it holds them for. ``labels``: one per unit or None."""
    F = np.asarray(F).reshape(len(x), -1)
    for j in range(F.shape[1]):
        ax.plot(x, _shown(F[:, j]), color=color, ls="-" if j == 0 else (0, (4, 1 + j)),
                drawstyle="steps-post" if ev.method == "mpc" else "default",
                label=None if labels is None else labels[j])


def draw_response(evaluations, kind: str, title: str | None = None):
    """v1, coupler deflection and F of one response kind, every design overlaid (one colour each)."""
    palette = colors(evaluations)
    fig, axes = _figure(3, 1, (9, 7.5), sharex=True)
    for ev in evaluations:
        r = ev.responses.get(kind)
        if r is None:
            continue
        color = palette[ev.name]
        axes[0].plot(r.t, _shown(r.v1), color=color, label=label(ev))
        axes[1].plot(r.t, _shown(r.deflection), color=color, label=label(ev))
        _plot_forces(axes[2], r.t, r.F, color, ev, [label(ev)] * np.size(r.F[0]))
    for ax, text in zip(axes, ("v1 (m/s)", "x1 - x2 (m)", "F (N), one line per powered unit")):
        ax.set_ylabel(text)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    _legend_outside(axes[0])
    axes[0].set_title(title or f"{kind} response")
    return fig


def response_figure(evaluations, kind: str, path, title: str | None = None) -> Path:
    """:func:`draw_response` saved to ``path``."""
    return _save(draw_response(evaluations, kind, title), path)


def draw_per_design(evaluations, kind: str, title: str):
    """One row per design: its force F (each powered unit; limits dashed), its coupler deflection
    (its limit dashed) and v1 (v_ref dotted for the speed task), for one response kind.

    Returns ``None`` when no design has that response.
    """
    rows = [ev for ev in evaluations if ev.responses.get(kind) is not None]
    if not rows:
        return None
    palette = colors(evaluations)
    fig, axes = _figure(len(rows), 3, (13, 1.9 * len(rows) + 0.9), sharex=True, squeeze=False)
    for (ax_f, ax_d, ax_v), ev in zip(axes, rows):
        r = ev.responses[kind]
        color = palette[ev.name]
        names = ev.design.plant.input_names if ev.design is not None else ()
        units = np.size(r.F[0])
        _plot_forces(ax_f, r.t, r.F, color, ev, [plot_label(names[j]) if units > 1 and j < len(names) else None
                                                 for j in range(units)])
        if units > 1:
            ax_f.legend(fontsize=7)
        policy = getattr(ev.design, "controller", None)
        if policy is not None:
            for value in sorted(set(np.concatenate([policy.F_min, policy.F_max]).tolist())):
                ax_f.axhline(value, color="r", lw=0.8, ls="--")
            limit = policy.settings.deflection_max
            if limit is not None:
                for sign in (1, -1):
                    ax_d.axhline(sign * limit, color="r", lw=0.8, ls="--", label="deflection limit")
            if policy.v_ref is not None:
                ax_v.axhline(policy.v_ref, color="0.3", lw=0.8, ls=":", label="v_ref")
        ax_d.plot(r.t, _shown(r.deflection), color=color)
        ax_v.plot(r.t, _shown(r.v1), color=color)
        ax_f.set_ylabel(f"{label(ev)}\nF (N)", fontsize=8)
        ax_d.set_ylabel("x1 - x2 (m)", fontsize=8)
        ax_v.set_ylabel("v1 (m/s)", fontsize=8)
    return _finish_rows(fig, axes, ("force (limits dashed)", "coupler deflection (limit dashed)",
                                    "engine speed (v_ref dotted)"), "t (s)", title)


def _finish_rows(fig, axes, column_titles, xlabel: str, title: str):
    """The common finish of a one-row-per-design figure: light grids and small ticks on every
    panel, a title over each column, the x label under the last row."""
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax, column in zip(axes[0], column_titles):
        ax.set_title(column)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    fig.suptitle(title)
    return fig


def per_design_figure(evaluations, kind: str, path, title: str) -> Path | None:
    """:func:`draw_per_design` saved to ``path`` (nothing written when there is nothing to draw)."""
    fig = draw_per_design(evaluations, kind, title)
    return None if fig is None else _save(fig, path)


RUN_TITLES = {"impulse": "unit force impulse on the engine", "initial": "speed task from rest"}


def _coupler_limits(ev):
    """``(min, max)`` coupler forces an MPC design keeps (N, per coupler), or None."""
    settings = getattr(getattr(ev.design, "controller", None), "settings", None)
    if settings is None or getattr(settings, "coupler_force_max", None) is None:
        return None
    return settings.coupler_force_min, settings.coupler_force_max


def draw_coupler_forces(evaluations):
    """Peak tension (above 0) and compression (below 0) of every coupler, along the train: one
    panel per run the metrics come from, one colour per design, a design's coupler limits dashed.

    Returns ``None`` for a train without couplers or with no evaluated design.
    """
    rows = [ev for ev in evaluations if ev.coupler_forces is not None]
    runs = list(dict.fromkeys(ev.coupler_forces.run for ev in rows))
    if not runs:
        return None
    palette = colors(evaluations)
    fig, axes = _figure(len(runs), 1, (9, 3.4 * len(runs) + 0.6), squeeze=False)
    for ax, run in zip(axes[:, 0], runs):
        for ev in (ev for ev in rows if ev.coupler_forces.run == run):
            cf = ev.coupler_forces
            j = np.arange(1, len(cf.max) + 1)
            style = dict(color=palette[ev.name], marker="." if len(j) > 30 else "o", ms=4, lw=1.2)
            ax.plot(j, _shown(cf.max), label=label(ev), **style)
            ax.plot(j, _shown(cf.min), **style)
            limits = _coupler_limits(ev)
            if limits is not None:
                for bound in limits:
                    ax.plot(j, np.broadcast_to(bound, j.shape), color=palette[ev.name], lw=0.9, ls="--")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel("coupler force (N)\ntension > 0 > compression")
        ax.set_title(RUN_TITLES.get(run, run) + (" (limits dashed)" if any(_coupler_limits(ev) is not None
                                                                           for ev in rows) else ""))
        ax.grid(True, alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
        _legend_outside(ax)
    axes[-1, 0].set_xlabel("coupler j (between units j and j + 1, from the head)")
    fig.suptitle("Peak coupler forces along the train")
    return fig


def coupler_forces_figure(evaluations, path) -> Path | None:
    """:func:`draw_coupler_forces` saved to ``path`` (nothing written when there is nothing to draw)."""
    fig = draw_coupler_forces(evaluations)
    return None if fig is None else _save(fig, path)


def draw_bode(evaluations, title: str = "Bode: force on the engine to v1"):
    """Magnitude (dB) and phase (deg) of the closed loop from an engine force to v1."""
    palette = colors(evaluations)
    fig, (ax_m, ax_p) = _figure(2, 1, (9, 6), sharex=True)
    for ev in evaluations:
        f = ev.frequency
        if f is None:
            continue
        ax_m.semilogx(f.omega, _shown(20 * np.log10(np.abs(f.to_v1))), color=palette[ev.name], label=label(ev))
        ax_p.semilogx(f.omega, _shown(np.degrees(np.unwrap(np.angle(f.to_v1)))), color=palette[ev.name],
                      label=label(ev))
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (rad/s)")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    _legend_outside(ax_m)
    ax_m.set_title(title)
    return fig


def bode_figure(evaluations, path, title: str = "Bode: force on the engine to v1") -> Path:
    """:func:`draw_bode` saved to ``path``."""
    return _save(draw_bode(evaluations, title), path)


def zoom_box(poles) -> tuple[float, float, float, float]:
    """``(re_lo, re_hi, im_lo, im_hi)`` around the slow oscillatory poles (the paper's story near
    +-0.5i): twice their largest modulus, at least 0.1."""
    poles = np.asarray(poles, dtype=complex).ravel()
    osc = poles[np.abs(poles.imag) > 1e-9]
    r = 2.0 * max(0.1, float(np.abs(osc).max())) if len(osc) else 1.0
    return -r, 0.25 * r, -r, r


def draw_root_locus(evaluations):
    """Root locus of ``u = -g v1``: the whole locus and a zoom on the slow oscillatory branches, with
    open-loop poles (x), the loop's zeros (o) and the closed-loop poles of output-gain designs (x)."""
    palette = colors(evaluations)
    fig, (ax_all, ax_zoom) = _figure(1, 2, (13, 5.5))
    locus = next((ev.root_locus for ev in evaluations if ev.root_locus is not None), None)
    for ax in (ax_all, ax_zoom):
        if locus is not None:
            poles = locus.poles
            ax.plot(_shown(poles.real), _shown(poles.imag), ".", ms=1.5, color="0.5", label="locus, g from 0 to 1000")
            ax.plot(poles[0].real, poles[0].imag, "x", color="k", ms=9, mew=1.5, label="open-loop poles")
            zeros = getattr(locus, "zeros", None)
            if zeros is not None and len(zeros):
                ax.plot(zeros.real, zeros.imag, "o", mfc="none", color="k", ms=9, label="zeros of the loop")
        for ev in evaluations:
            if ev.method == "output-feedback" and ev.modal is not None:
                gain = ev.design.details.get("gain")
                ax.plot(_shown(ev.modal.poles.real), _shown(ev.modal.poles.imag), "x", ms=10, mew=2,
                        color=palette[ev.name], label=f"{label(ev)} (g = {gain:.4g})")
        _s_axes(ax)
    ax_all.set_title("Root locus of the output loop u = -g v1")
    if locus is not None:
        re_lo, re_hi, im_lo, im_hi = zoom_box(locus.poles[0])
        ax_zoom.set_xlim(re_lo, re_hi)
        ax_zoom.set_ylim(im_lo, im_hi)
    ax_zoom.set_title("zoom on the slow oscillatory branches")
    _legend_outside(ax_zoom)
    return fig


def root_locus_figure(evaluations, path) -> Path:
    """:func:`draw_root_locus` saved to ``path``."""
    return _save(draw_root_locus(evaluations), path)


def draw_pole_map(evaluations):
    """Closed-loop poles of every design in one s-plane (x, one colour per design), legend outside;
    a second panel zooms on the slow poles."""
    palette = colors(evaluations)
    fig, (ax_all, ax_zoom) = _figure(1, 2, (13, 5.5))
    slow = []
    for ax in (ax_all, ax_zoom):
        for ev in evaluations:
            if ev.modal is None:
                continue
            ax.plot(_shown(ev.modal.poles.real), _shown(ev.modal.poles.imag), "x", ms=9, mew=1.8,
                    color=palette[ev.name], label=label(ev))
            if ax is ax_all:
                slow.append(ev.modal.poles)
        _s_axes(ax)
    ax_all.set_title("Closed-loop poles")
    if slow:
        re_lo, re_hi, im_lo, im_hi = zoom_box(np.concatenate(slow)[np.abs(np.concatenate(slow)) < 5.0]
                                              if np.any(np.abs(np.concatenate(slow)) < 5.0) else np.concatenate(slow))
        ax_zoom.set_xlim(re_lo, re_hi)
        ax_zoom.set_ylim(im_lo, im_hi)
    ax_zoom.set_title("zoom on the slow poles")
    _legend_outside(ax_zoom)
    return fig


def pole_map_figure(evaluations, path) -> Path:
    """:func:`draw_pole_map` saved to ``path``."""
    return _save(draw_pole_map(evaluations), path)


def color_range(data) -> tuple[float, float]:
    """The colour scale of a map: its finite range; a constant map gets a unit range around its
    value (not a 0.9-1.1 bar that suggests a variation)."""
    finite = np.asarray(data, dtype=float)[np.isfinite(data)]
    if not len(finite):
        return 0.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return lo - 0.5, hi + 0.5
    return lo, hi


def draw_small_multiples(mu, k, maps: dict, title: str, box=None, nominal=None, worst: dict | None = None,
                         label: str = ""):
    """One metric over the (mu, k) grid, a panel per design on one shared colour scale, each with
    the design box (dashed), the nominal point (star) and its worst point (circled) marked.

    ``maps`` is ``design -> values[i_mu][i_k]``, ``worst`` is ``design -> (mu, k)``.
    """
    names = list(maps)
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = _figure(rows, cols, (4.3 * cols + 1.2, 3.6 * rows + 0.6), squeeze=False, sharex=True,
                        sharey=True)
    from matplotlib.patches import Rectangle

    data = {name: _shown(values).T for name, values in maps.items()}
    vmin, vmax = color_range(np.concatenate([d.ravel() for d in data.values()]))
    mesh = None
    for ax, name in zip(axes.flat, names):
        mesh = ax.pcolormesh(mu, k, np.ma.masked_invalid(data[name]), shading="auto", cmap="viridis",
                             vmin=vmin, vmax=vmax)
        if box is not None:
            ax.add_patch(Rectangle((box.mu.low, box.k.low), box.mu.high - box.mu.low,
                                       box.k.high - box.k.low, fill=False, ec="w", lw=1.5, ls="--",
                                       label="[uncertainty] box"))
        if nominal is not None:
            ax.plot(*nominal, "*", color="r", ms=12, mec="w", label="nominal")
        if worst and worst.get(name) is not None:
            ax.plot(*worst[name], "o", ms=13, mfc="none", mec="m", mew=2, label="worst case")
        ax.set_title(plot_label(name), fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("mu (s/m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("k (N/m)")
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    if mesh is not None:
        fig.colorbar(mesh, ax=axes, label=label, shrink=0.9)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(dict(zip(labels, handles)).values(), dict(zip(labels, handles)).keys(), loc="outside lower center",
                   ncols=3, fontsize=8, facecolor="0.75")
    fig.suptitle(title)
    return fig


def small_multiples_figure(mu, k, maps: dict, path, title: str, box=None, nominal=None, worst=None,
                           label: str = "") -> Path:
    """:func:`draw_small_multiples` saved to ``path``."""
    return _save(draw_small_multiples(mu, k, maps, title, box, nominal, worst, label), path)


def _steps(pairs, x_max: float, before=np.nan):
    """x and y of a profile given as ``[[position, value], ...]`` "from that position on", to ``x_max``
    (``before`` ahead of the first position)."""
    pairs = [tuple(p) for p in pairs]
    if not pairs:
        return np.array([]), np.array([])
    xs = [min(0.0, pairs[0][0])] + [p for p, _ in pairs] + [x_max]
    ys = [before] + [v for _, v in pairs] + [pairs[-1][1]]
    return np.array(xs, dtype=float), np.array(ys, dtype=float)


def draw_route(evaluations, route: dict, title: str = "Along the route, on the nonlinear train"):
    """Every design driven over the route, against the engine's position (m): engine speed with the
    speed limits, traction, coupler force (the largest tension and compression over the couplers),
    and the grade; one colour per design (as every figure).

    ``route`` is results.json's ``problem.route``.  Returns ``None`` when no design has a route run.
    """
    runs = [ev for ev in evaluations if getattr(ev, "route", None) is not None]
    if not runs:
        return None
    palette = colors(evaluations)
    fig, axes = _figure(4, 1, (10, 9.5), sharex=True)
    length = float(route["length"])
    xs, ys = _steps(route["speed_limit"], length)
    if len(xs):
        axes[0].step(xs, ys, where="post", color="r", lw=1.0, ls="--", label="speed limit")
    for ev in runs:
        r = ev.route
        color = palette[ev.name]
        axes[0].plot(r.position, _shown(r.x[:, 1]), color=color, label=label(ev))
        _plot_forces(axes[1], r.position, r.F, color, ev, [label(ev)] * np.size(r.F[0]))
        if r.coupler_force.shape[1]:
            axes[2].plot(r.position, _shown(r.coupler_force.max(axis=1)), color=color, label=label(ev))
            if r.coupler_force.shape[1] > 1:
                axes[2].plot(r.position, _shown(r.coupler_force.min(axis=1)), color=color, ls="--")
    xs, ys = _steps(route["grade"], length, before=route["grade"][0][1] if route["grade"] else 0.0)
    axes[3].step(xs, 1000.0 * ys, where="post", color="0.3")
    axes[3].axhline(0.0, color="k", lw=0.5)
    texts = ("engine speed v1 (m/s)", "traction F (N), one line per powered unit",
             "coupler force (N), tension +" + ("\n(largest solid, smallest dashed)" if any(
                 ev.route.coupler_force.shape[1] > 1 for ev in runs) else ""),
             "grade (per mille, rise/run)")
    for ax, text in zip(axes, texts):
        ax.set_ylabel(text, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("engine position along the route (m)")
    axes[-1].set_xlim(min(0.0, float(np.nanmin([ev.route.position.min() for ev in runs]))), length)
    _legend_outside(axes[0])
    axes[0].set_title(title)
    return fig


def route_figure(evaluations, route: dict, path, title: str = "Along the route, on the nonlinear train") -> Path | None:
    """:func:`draw_route` saved to ``path`` (nothing written when there is nothing to draw)."""
    fig = draw_route(evaluations, route, title)
    return None if fig is None else _save(fig, path)


def draw_route_each(evaluations, route: dict, title: str = "Each design along the route"):
    """One row per design with a route run: the speed of every unit (limits dashed), its traction,
    and the force in every coupler, against the engine's position (m).  ``None`` when there is none."""
    runs = [ev for ev in evaluations if getattr(ev, "route", None) is not None]
    if not runs:
        return None
    palette = colors(evaluations)
    fig, axes = _figure(len(runs), 3, (13, 2.0 * len(runs) + 0.9), sharex=True, squeeze=False)
    length = float(route["length"])
    xs, ys = _steps(route["speed_limit"], length)
    for (ax_v, ax_f, ax_c), ev in zip(axes, runs):
        r = ev.route
        color = palette[ev.name]
        if len(xs):
            ax_v.step(xs, ys, where="post", color="r", lw=0.8, ls="--")
        V = r.x[:, 1::2]
        for i in range(V.shape[1]):
            ax_v.plot(r.position, _shown(V[:, i]), color=color, lw=1.2 if i == 0 else 0.6,
                      alpha=1.0 if i == 0 else 0.6)
        _plot_forces(ax_f, r.position, r.F, color, ev)
        for j in range(r.coupler_force.shape[1]):
            ax_c.plot(r.position, _shown(r.coupler_force[:, j]), color=color, lw=0.7)
        ax_v.set_ylabel(f"{label(ev)}\n({plot_label(ev.route.status)})\nv (m/s)", fontsize=8)
        ax_f.set_ylabel("F (N)", fontsize=8)
        ax_c.set_ylabel("coupler force (N)", fontsize=8)
    return _finish_rows(fig, axes, ("speed of every unit (engine thick; limits dashed)", "traction",
                                    "force in every coupler (tension +)"), "engine position (m)", title)


def route_each_figure(evaluations, route: dict, path, title: str = "Each design along the route") -> Path | None:
    """:func:`draw_route_each` saved to ``path`` (nothing written when there is nothing to draw)."""
    fig = draw_route_each(evaluations, route, title)
    return None if fig is None else _save(fig, path)
