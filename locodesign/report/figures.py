"""Matplotlib figures of evaluations (the paper's Figs. 2-7 and more).

Every function takes evaluations and a path, draws with the non-interactive
Agg backend and returns the path; nothing here solves anything.  Design names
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


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight", metadata={"Software": None})
    _plt().close(fig)
    return path


def _s_plane(fig, ax, title, path) -> Path:
    """Axes, labels and legend of an s-plane plot, then save."""
    ax.axvline(0, color="k", lw=0.5)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("Re s (1/s)")
    ax.set_ylabel("Im s (rad/s)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def response_figure(evaluations, kind: str, path, title: str | None = None) -> Path:
    """v1, coupler deflection and F of one response kind, every design overlaid."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for ev in evaluations:
        r = ev.responses.get(kind)
        if r is None:
            continue
        axes[0].plot(r.t, _shown(r.v1), label=plot_label(ev.name))
        axes[1].plot(r.t, _shown(r.deflection), label=plot_label(ev.name))
        axes[2].plot(r.t, _shown(r.F[:, 0] if r.F.ndim == 2 else r.F), label=plot_label(ev.name),
                     drawstyle="steps-post" if ev.method == "mpc" else "default")
    for ax, label in zip(axes, ("v1 (m/s)", "x1 - x2 (m)", "F (N)")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].legend(fontsize=8, ncol=2)
    axes[0].set_title(title or f"{kind} response")
    return _save(fig, path)


def per_design_figure(evaluations, kind: str, path, title: str) -> Path | None:
    """One row per design: its force F and its coupler deflection for one response kind.

    Returns ``None`` (and writes nothing) when no design has that response.
    """
    plt = _plt()
    rows = [ev for ev in evaluations if ev.responses.get(kind) is not None]
    if not rows:
        return None
    limited = False
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 1.9 * len(rows) + 0.8), sharex=True, squeeze=False)
    for (ax_f, ax_d), ev in zip(axes, rows):
        r = ev.responses[kind]
        F = r.F.reshape(len(r.t), -1)
        names = ev.design.plant.input_names if ev.design is not None else ()
        for j in range(F.shape[1]):
            ax_f.plot(r.t, _shown(F[:, j]), drawstyle="steps-post" if ev.method == "mpc" else "default",
                      label=plot_label(names[j]) if F.shape[1] > 1 and j < len(names) else None)
        if F.shape[1] > 1:
            ax_f.legend(fontsize=7)
        policy = getattr(ev.design, "controller", None)
        if policy is not None:
            limited = True
            for value in set(np.concatenate([policy.F_min, policy.F_max]).tolist()):
                ax_f.axhline(value, color="r", lw=0.8, ls="--")
        ax_d.plot(r.t, _shown(r.deflection))
        ax_f.set_ylabel(f"{plot_label(ev.name)}\nF (N)", fontsize=8)
        ax_d.set_ylabel("x1 - x2 (m)", fontsize=8)
        for ax in (ax_f, ax_d):
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
    axes[0, 0].set_title("force (limits dashed)" if limited else "force")
    axes[0, 1].set_title("coupler deflection")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    fig.suptitle(title)
    return _save(fig, path)


def bode_figure(evaluations, path, title: str = "Bode: force on the engine to v1") -> Path:
    """Magnitude (dB) and phase (deg) of the closed loop from an engine force to v1."""
    plt = _plt()
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ev in evaluations:
        f = ev.frequency
        if f is None:
            continue
        ax_m.semilogx(f.omega, _shown(20 * np.log10(np.abs(f.to_v1))), label=plot_label(ev.name))
        ax_p.semilogx(f.omega, _shown(np.degrees(np.unwrap(np.angle(f.to_v1)))), label=plot_label(ev.name))
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (rad/s)")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8, ncol=2)
    ax_m.set_title(title)
    return _save(fig, path)


def root_locus_figure(evaluations, path) -> Path:
    """Root locus of ``u = -g v1`` with the closed-loop poles of output-feedback designs marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    locus = next((ev.root_locus for ev in evaluations if ev.root_locus is not None), None)
    if locus is not None:
        poles = locus.poles
        ax.plot(_shown(poles.real), _shown(poles.imag), ".", ms=1.5, color="0.4")
        ax.plot(poles[0].real, poles[0].imag, "x", color="k", ms=8, label="open-loop poles")
    for ev in evaluations:
        if ev.method == "output-feedback" and ev.modal is not None:
            gain = ev.design.details.get("gain")
            ax.plot(_shown(ev.modal.poles.real), _shown(ev.modal.poles.imag), "o", mfc="none", ms=9,
                    label=f"{plot_label(ev.name)} (g = {gain:.4g})")
    return _s_plane(fig, ax, "Root locus of the output loop u = -g v1", path)


def pole_map_figure(evaluations, path) -> Path:
    """Closed-loop poles of every design in one s-plane."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    markers = "os^vD<>ph*"
    for i, ev in enumerate(evaluations):
        if ev.modal is None:
            continue
        ax.plot(_shown(ev.modal.poles.real), _shown(ev.modal.poles.imag), markers[i % len(markers)], mfc="none", ms=8,
                label=plot_label(ev.name))
    return _s_plane(fig, ax, "Closed-loop poles", path)


def heatmap_figure(mu, k, values, path, title: str, box=None, nominal=None, label: str = "") -> Path:
    """A metric over the (mu, k) grid, with the design box and the nominal point marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 5))
    data = _shown(values).T
    mesh = ax.pcolormesh(mu, k, np.ma.masked_invalid(data), shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=label)
    if box is not None:
        ax.add_patch(plt.Rectangle((box.mu.low, box.k.low), box.mu.high - box.mu.low, box.k.high - box.k.low,
                                   fill=False, ec="w", lw=1.5, ls="--", label="[uncertainty] box"))
    if nominal is not None:
        ax.plot(*nominal, "r*", ms=12, label="nominal")
    ax.set_xlabel("mu")
    ax.set_ylabel("k (N/m)")
    ax.set_title(title)
    if box is not None or nominal is not None:
        ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path)
