"""The site's figures as SVG files, drawn with matplotlib's Agg-free SVG canvas (no pyplot)."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def _figure(w: float, h: float):
    from matplotlib.backends.backend_svg import FigureCanvasSVG
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasSVG(fig)
    return fig


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="svg", metadata={"Date": None})  # no date: the same input, the same file
    return path


def ds_vs_latency(rows: Sequence[Mapping], path: Path) -> Path:
    """DS against latency [ms], one point per row, error bars = std over seeds."""
    fig = _figure(7.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    pts = [r for r in rows if r.get("latency_ms") is not None and r.get("driving_score") is not None]
    for i, r in enumerate(pts):
        ax.errorbar(r["latency_ms"], r["driving_score"], xerr=r["std"].get("latency_ms") or 0.0,
                    yerr=r["std"].get("driving_score") or 0.0, fmt="osD^v"[i // 10 % 5], capsize=3,
                    label=r["agent"])
    if pts:
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    else:
        ax.text(0.5, 0.5, "no rows with a latency", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("Latency [ms]")
    ax.set_ylabel("Driving score")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def ds_lost(by_kind: Mapping[str, float], by_type: Mapping[str, float], path: Path,
            top: int = 15) -> Path:
    """Two horizontal bar charts: suite-mean DS points lost by infraction kind and by type."""
    fig = _figure(9.0, 0.3 * max(len(by_kind), min(len(by_type), top), 3) + 1.2)
    for i, (title, data) in enumerate((("by infraction kind", by_kind),
                                       (f"by scenario type (top {top})", by_type))):
        ax = fig.add_subplot(1, 2, i + 1)
        items = list(data.items())[:top][::-1]
        if items:
            ax.barh([k for k, _ in items], [v for _, v in items], color="#c0504d")
        ax.set_title(f"DS lost, {title}", fontsize=9)
        ax.set_xlabel("DS points of the suite mean")
        ax.tick_params(labelsize=7)
        ax.grid(True, axis="x", alpha=0.3)
    return _save(fig, path)


def trajectory(xy, route_xy, marks: Sequence[Mapping], path: Path) -> Path:
    """Bird's-eye view: the route, the driven trajectory, infraction places and actors hit."""
    fig = _figure(7.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    if route_xy is not None:
        ax.plot(route_xy[:, 0], route_xy[:, 1], color="#9bbbd9", lw=6, alpha=0.6, label="route")
    if xy is not None:
        x, y = xy
        ax.plot(x, y, color="#1f4e79", lw=1.5, label="ego")
        ax.plot(x[:1], y[:1], "o", color="#1f4e79", ms=5)
        ax.plot(x[-1:], y[-1:], "s", color="#1f4e79", ms=5, label="end")
    kinds = sorted({m["kind"] for m in marks})
    for i, kind in enumerate(kinds):
        ms = [m for m in marks if m["kind"] == kind]
        ax.plot([m["x"] for m in ms], [m["y"] for m in ms], "Xv^Ds*"[i % 6], ms=9, ls="none",
                color=f"C{(i + 3) % 10}", label=kind)
        for m in ms:
            if m["actor"]:
                ax.annotate(m["actor"], (m["x"], m["y"]), xytext=(4, 6), textcoords="offset points",
                            fontsize=7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()  # y points to the right of x (CARLA's frame): seen from above
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    return _save(fig, path)


def speed(xy, hz: float, path: Path) -> Path:
    """Speed [m/s] over time [s], from the per-tick positions."""
    x, y = xy
    v = np.hypot(np.diff(x), np.diff(y)) * hz
    t = np.arange(1, len(x)) / hz
    fig = _figure(7.0, 2.4)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(t, v, color="#1f4e79", lw=1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [m/s]")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)
