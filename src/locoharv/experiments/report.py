"""``report.html`` of a harvest run: success summary, outcome table and the paper's Fig. 8 plots.

One self-contained HTML file (figures embedded as base64 PNG, no scripts, no network) that opens
from the run folder: the success rate with its Wilson 95 % interval under the strict scoring and
beside it the lenient one, the detector, cycle times, the count of each outcome code under both,
the load that broke each weld (detach modes) and the collateral damage, the cycle's steps
against their physical bound (``experiments.cycle_bound``), a table of the trials
with links to their logs and MCAP episodes, and per
trial the Fig. 8-style plots: positions and ZYX Euler angles of the three end-effectors and the
target over time, their 3D paths, the joint values of each arm and the mission's states.

Figures are drawn on :class:`matplotlib.figure.Figure` directly (no pyplot, no global state), so
the report renders headless in any process.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from locoharv.config import format_assignments
from locoharv.experiments.recording import END_EFFECTORS, pose_series

__all__ = ["build_report", "summary_figure", "trial_figure", "write_report"]

_DPI = 72
_PALETTE = 128
_COLOURS = {
    "spot_hand": "tab:blue",
    "left_ee": "tab:green",
    "right_ee": "tab:orange",
    "target": "black",
    "base": "tab:gray",
}
_ARMS = ("spot_arm", "left_arm", "right_arm")
_AXES = ("x", "y", "z")
_ANGLES = ("yaw (Z)", "pitch (Y)", "roll (X)")
_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
table { border-collapse: collapse; margin: 1em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
tr.fail td { background: #fff3f0; }
details { margin: 0.5em 0; } summary { cursor: pointer; font-weight: 600; }
img { max-width: 100%; } pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; }
"""


def _png(fig: Figure) -> str:
    fig.set_dpi(_DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())  # (h, w, 4)
    # Line plots need few colours: an adaptive palette makes the PNG about 3× smaller.
    image = Image.fromarray(rgba[..., :3]).quantize(colors=_PALETTE)
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(fig: Figure, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{_png(fig)}">'


def _style(name: str) -> dict[str, Any]:
    if name == "target":
        return {"color": "black", "linestyle": "--", "linewidth": 1.2}
    return {"color": _COLOURS.get(name), "linewidth": 1.4}


def _states(log: Sequence[Any]) -> list[tuple[float, str]]:
    """``(start time [s], state)`` of each state the log enters, in order."""
    out: list[tuple[float, str]] = []
    t = 0.0
    for entry in log:
        if not isinstance(entry, Mapping):
            continue
        value = entry.get("time", entry.get("t"))
        t = float(value) if isinstance(value, int | float) else t
        state = entry.get("state", entry.get("to"))
        if isinstance(state, str) and (not out or out[-1][1] != state):
            out.append((t, state))
    return out


def trial_figure(result: Mapping[str, Any]) -> Figure | None:
    """The Fig. 8-style plots of one trial, or None when it has no recording.

    Rows: positions x, y, z [m]; ZYX Euler angles [deg]; joint values per arm [rad]. Right
    column: the 3D paths of the end-effectors and the target, and the mission's state timeline.
    """
    recording: Mapping[str, Any] = result.get("recording") or {}
    t = np.asarray(recording.get("t", []), dtype=float)  # (n,)
    poses = pose_series(recording)
    if len(t) == 0 or not poses:
        return None
    # A fixed grid, not constrained layout: that would triple the drawing time of 11 axes.
    fig = Figure(figsize=(16, 10))
    grid = fig.add_gridspec(
        3, 4, left=0.05, right=0.98, bottom=0.06, top=0.92, wspace=0.4, hspace=0.38
    )
    pos_axes = [fig.add_subplot(grid[0, c]) for c in range(3)]
    ang_axes = [fig.add_subplot(grid[1, c], sharex=pos_axes[c]) for c in range(3)]
    # Fig. 8 plots the three end-effectors and the target; other poses (the base) go to 3D only.
    timed = {k: v for k, v in poses.items() if k in (*END_EFFECTORS, "target")} or poses
    for name, (p, euler) in timed.items():
        n = min(len(t), len(p), len(euler))
        angles = np.degrees(np.unwrap(euler[:n], axis=0))  # no ±180° jumps
        for c in range(3):
            pos_axes[c].plot(t[:n], p[:n, c], label=name, **_style(name))
            ang_axes[c].plot(t[:n], angles[:, c], label=name, **_style(name))
    for c in range(3):
        pos_axes[c].set_ylabel(f"{_AXES[c]} [m]")
        ang_axes[c].set_ylabel(f"{_ANGLES[c]} [deg] (unwrapped)")
        ang_axes[c].set_xlabel("time [s]")
        for ax in (pos_axes[c], ang_axes[c]):
            ax.grid(alpha=0.3)
    pos_axes[0].legend(loc="best", fontsize="small")
    pos_axes[1].set_title("end-effector and target positions (world frame)")
    ang_axes[1].set_title("ZYX Euler angles")

    joints: Mapping[str, Any] = recording.get("joints") or {}
    arms = [a for a in _ARMS if a in joints] + sorted(a for a in joints if a not in _ARMS)
    for c, arm in enumerate(arms[:3]):
        ax = fig.add_subplot(grid[2, c], sharex=pos_axes[c])
        q = np.asarray(joints[arm], dtype=float)
        q = q.reshape(len(q), -1)  # (n, dof)
        n = min(len(t), len(q))
        names = list((recording.get("columns") or {}).get(f"{arm}_q", ()))
        for j in range(q.shape[1]):
            label = str(names[j]) if j < len(names) else f"q{j + 1}"
            ax.plot(t[:n], q[:n, j], linewidth=1.0, label=label)
        ax.set_title(f"{arm} joints")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("[rad]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="x-small", ncol=2)

    ax3 = fig.add_subplot(grid[0:2, 3], projection="3d")
    for name, (p, _euler) in poses.items():
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], label=name, **_style(name))
        ax3.scatter(*p[0], color=_style(name)["color"], s=12)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("3D paths (dot: start)")

    ax_s = fig.add_subplot(grid[2, 3])
    states = _states(result.get("log") or [])
    end = float(result.get("sim_time_s") or t[-1])
    names = list(dict.fromkeys(s for _, s in states))
    for k, (start, state) in enumerate(states):
        stop = states[k + 1][0] if k + 1 < len(states) else end
        ax_s.barh(names.index(state), max(stop - start, 1e-3), left=start, height=0.6)
    ax_s.set_yticks(range(len(names)), names, fontsize="x-small")
    ax_s.invert_yaxis()
    ax_s.set_xlabel("time [s]")
    ax_s.set_title("mission states")
    ax_s.grid(alpha=0.3, axis="x")
    cycle = result.get("cycle_time_s")
    fig.suptitle(
        f"trial {result.get('trial')} (run seed {result.get('seed')}): {result.get('outcome')}"
        + (f", cycle {cycle:.1f} s" if isinstance(cycle, int | float) else "")
    )
    return fig


def summary_figure(summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]]) -> Figure:
    """Outcome counts (bars) and the cycle times of the successful trials (histogram)."""
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    ax_o, ax_c = fig.subplots(1, 2)
    outcomes: Mapping[str, int] = summary.get("outcomes") or {}
    codes = list(outcomes)
    colours = ["tab:green" if c == "success" else "tab:red" for c in codes]
    ax_o.barh(range(len(codes)), [outcomes[c] for c in codes], color=colours)
    ax_o.set_yticks(range(len(codes)), codes)
    ax_o.invert_yaxis()
    ax_o.set_xlabel("trials")
    ax_o.set_title("outcomes")
    cycles = [
        float(r["cycle_time_s"])
        for r in results
        if r.get("success") and isinstance(r.get("cycle_time_s"), int | float)
    ]
    if cycles:
        ax_c.hist(cycles, bins=min(20, max(5, len(cycles) // 2)), color="tab:blue")
        ax_c.axvline(float(np.median(cycles)), color="black", linestyle="--", label="median")
        ax_c.legend()
    else:
        ax_c.text(0.5, 0.5, "no successful trial", ha="center", va="center")
    ax_c.set_xlabel("cycle time [s] (simulated)")
    ax_c.set_title("cycle time of the successful trials")
    return fig


def _fmt(value: Any, spec: str = ".2f", unit: str = "") -> str:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return f"{value:{spec}}{unit}"
    return "–"


def _rate_text(scored: Mapping[str, Any]) -> str:
    lo, hi = scored.get("wilson_95") or (None, None)
    rate = scored.get("success_rate")
    return (
        f"{scored.get('successes')}: {_fmt(rate and 100 * rate, '.0f', ' %')} "
        f"[{_fmt(lo and 100 * lo, '.0f')}, {_fmt(hi and 100 * hi, '.0f')}] %"
    )


def _detector_text(detector: Any) -> str:
    if detector is None:
        return "none (motion capture)"
    records = detector if isinstance(detector, list) else [detector]
    return "; ".join(
        str(d.get("model")) + (f" (sha256 {d['sha256']})" if d.get("sha256") else "")
        for d in records
    )


def _summary_table(summary: Mapping[str, Any]) -> str:
    cycle = summary.get("cycle_time_s") or {}
    over = summary.get("cycle_over_bound") or {}  # a summary from before the bound: none
    rows = [
        ("trials", f"{summary.get('trials')} of {summary.get('trials_planned')}"),
        ("successes, strict: rate (Wilson 95 %)", _rate_text(summary)),
        (
            "successes, lenient (scoring before issue 17)",
            _rate_text(summary.get("lenient") or {}),
        ),
        ("detector", _detector_text(summary.get("detector"))),
        (
            "cycle time median / p90 [s]",
            f"{_fmt(cycle.get('median'), '.1f')} / {_fmt(cycle.get('p90'), '.1f')}",
        ),
        (
            "cycle / bound median / p95",
            f"{_fmt(over.get('median'))} / {_fmt(over.get('p95'))}",
        ),
        ("attempts per success", _fmt(summary.get("attempts_per_success"))),
        ("real-time factor", _fmt(summary.get("real_time_factor"), ".2f", "×")),
        ("trials per CPU-hour", _fmt(summary.get("trials_per_cpu_hour"), ".0f")),
    ]
    body = "".join(f"<tr><td>{k}</td><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _productivity_table(summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]]) -> str:
    """Fruit per hour, pick efficiency, damage per fruit and the time split
    (``experiments.productivity``), and each row trial's fruit; empty for a summary without
    them."""
    if summary.get("fruit_per_hour") is None:
        return ""
    efficiency = summary.get("pick_efficiency") or {}
    split = summary.get("time_split_s") or {}
    total = sum(float(v) for v in split.values()) or 1.0
    rows = [
        ("fruit harvested", str(summary.get("fruit_harvested"))),
        (
            "fruit per hour (simulated time, walking included)",
            _fmt(summary["fruit_per_hour"], ".0f"),
        ),
        (
            "pick efficiency: of reachable / of all fruit",
            f"{_fmt(efficiency.get('reachable'))} / {_fmt(efficiency.get('all'))}",
        ),
        ("fruit damaged per fruit harvested", _fmt(summary.get("collateral_per_fruit"), ".3f")),
    ]
    rows += [
        (f"time: {k} [s]", f"{_fmt(v, '.1f')} ({_fmt(100 * float(v) / total, '.0f')} %)")
        for k, v in split.items()
    ]
    body = "".join(f"<tr><td>{k}</td><td>{html.escape(v)}</td></tr>" for k, v in rows)
    per_trial = [
        f"<tr><td>{r['trial']}</td><td>{r['harvested']}</td><td>{r.get('reachable')}</td>"
        f"<td>{r.get('fruit_total')}</td><td>{r.get('stances')}</td>"
        f"<td>{html.escape(', '.join(str(f['outcome']) for f in r.get('fruit_outcomes') or ()))}"
        "</td></tr>"
        for r in results
        if r.get("harvested") is not None
    ]
    head = (
        "<tr><th>trial</th><th>harvested</th><th>reachable</th><th>fruit</th>"
        "<th>stances</th><th>each fruit tried</th></tr>"
    )
    trials = f"<table>{head}{''.join(per_trial)}</table>" if per_trial else ""
    return f"<table>{body}</table>{trials}"


def _bound_table(results: Sequence[Mapping[str, Any]]) -> str:
    """Per step of the successful trials' cycles (in the order they ran), the medians of the
    planned, least (``bound_s``) and executed times and of the gap executed − bound [s]."""
    by_step: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        if r.get("success"):
            for t in r.get("timing") or ():
                by_step.setdefault(str(t["step"]), []).append(t)
    if not by_step:
        return "<p>no successful trial with its cycle's steps</p>"

    def median(rows: Sequence[Mapping[str, Any]], key: str) -> float | None:
        values = [float(t[key]) for t in rows if t.get(key) is not None]
        return float(np.median(values)) if values else None

    body = []
    for step, rows in by_step.items():
        executed, bound = median(rows, "executed_s"), median(rows, "bound_s")
        gaps = [
            float(t["executed_s"]) - float(t["bound_s"])
            for t in rows
            if t.get("executed_s") is not None
        ]
        body.append(
            f"<tr><td>{html.escape(step)}</td><td>{html.escape(str(rows[0].get('arm')))}</td>"
            f"<td>{len(rows)}</td><td>{_fmt(median(rows, 'planned_s'))}</td>"
            f"<td>{_fmt(bound)}</td><td>{_fmt(executed)}</td>"
            f"<td>{_fmt(float(np.median(gaps)) if gaps else None)}</td></tr>"
        )
    head = (
        "<tr><th>step</th><th>moves</th><th>trials</th><th>planned [s]</th>"
        "<th>bound [s]</th><th>executed [s]</th><th>executed − bound [s]</th></tr>"
    )
    return f"<table>{head}{''.join(body)}</table>"


def _outcome_table(summary: Mapping[str, Any]) -> str:
    outcomes: Mapping[str, int] = summary.get("outcomes") or {}
    lenient: Mapping[str, int] = (summary.get("lenient") or {}).get("outcomes") or {}
    n = max(1, int(summary.get("trials") or 0))
    codes = list(outcomes) + [c for c in lenient if c not in outcomes]
    body = "".join(
        f"<tr><td>{html.escape(code)}</td><td>{outcomes.get(code, 0)}</td>"
        f"<td>{100 * outcomes.get(code, 0) / n:.0f} %</td><td>{lenient.get(code, 0)}</td></tr>"
        for code in codes
    )
    head = "<tr><th>outcome</th><th>trials (strict)</th><th>share</th><th>lenient</th></tr>"
    return f"<table>{head}{body}</table>"


def _damage_table(summary: Mapping[str, Any]) -> str:
    """Detach modes (which load broke each weld) and the collateral damage."""
    modes: Mapping[str, Any] = summary.get("detach_modes") or {}
    rows: list[tuple[str, Mapping[str, Any]]] = []
    for whose in ("target", "other"):
        for kind, counts in (modes.get(whose) or {}).items():
            rows.append((f"{whose} fruit: {kind}", counts))
    for key, label in (("successes", "strict successes"), ("lenient_successes", "lenient")):
        if key in modes:
            rows.append((f"target detached, {label}", modes[key]))
    names = list(dict.fromkeys(m for _, counts in rows for m in counts))
    head = "".join(f"<th>{html.escape(m)}</th>" for m in names)
    body = "".join(
        f"<tr><td>{html.escape(label)}</td>"
        + "".join(f"<td>{counts.get(m, 0)}</td>" for m in names)
        + "</tr>"
        for label, counts in rows
    )
    collateral: Mapping[str, Any] = summary.get("collateral") or {}
    labels = {
        "trials": "trials with collateral damage",
        "fruit_detached": "other fruit detached",
        "peduncles_broken": "other peduncles torn off",
        "lenient_successes": "of them lenient successes",
    }
    damage = "".join(
        f"<tr><td>{html.escape(labels.get(k, k))}</td><td>{v}</td></tr>"
        for k, v in collateral.items()
    )
    return (
        f"<table><tr><th>weld broken by</th>{head}</tr>{body}</table>"
        f"<table><tr><th>collateral</th><th>count</th></tr>{damage}</table>"
    )


def _detachments(result: Mapping[str, Any]) -> str:
    """``fruit 3 detached (twist); fruit 5 peduncle_broken (pull)``, or ``–``."""
    target = result.get("target_fruit")
    parts = [
        f"{'target' if e.get('fruit') == target else 'fruit ' + str(e.get('fruit'))} "
        f"{e.get('kind')} ({e.get('mode', '?')})"
        for e in result.get("events") or ()
    ]
    return "; ".join(parts) or "–"


def _trials_table(results: Sequence[Mapping[str, Any]]) -> str:
    head = (
        "<tr><th>trial</th><th>world seed</th><th>outcome</th><th>lenient</th>"
        "<th>detachments</th><th>attempts</th>"
        "<th>cycle [s]</th><th>sim [s]</th><th>wall [s]</th><th>files</th></tr>"
    )
    rows = []
    for r in results:
        i = int(r["trial"])
        files = (
            f'<a href="trials/trial_{i:04d}.json">log</a> · '
            f'<a href="episodes/trial_{i:04d}.mcap">mcap</a>'
        )
        rows.append(
            f'<tr class="{"ok" if r.get("success") else "fail"}">'
            f'<td><a href="#trial-{i}">{i}</a></td><td>{r.get("world_seed", "–")}</td>'
            f"<td>{html.escape(str(r.get('outcome')))}</td>"
            f"<td>{html.escape(str(r.get('outcome_lenient', '–')))}</td>"
            f"<td>{html.escape(_detachments(r))}</td><td>{r.get('attempts')}</td>"
            f"<td>{_fmt(r.get('cycle_time_s'), '.1f')}</td>"
            f"<td>{_fmt(r.get('sim_time_s'), '.1f')}</td>"
            f"<td>{_fmt(r.get('wall_time_s'), '.1f')}</td><td>{files}</td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


def build_report(summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]]) -> str:
    """The report as one HTML document.

    Args:
        summary: the run's ``summary.json`` content.
        results: the trial results (JSON form), in trial order.
    """
    config: Mapping[str, Any] = summary.get("config") or {}
    title = (
        f"Harvest: {config.get('scene', '?')} scene, {config.get('perception', '?')} "
        f"perception, seed {config.get('seed', '?')}"
    )
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
    ]
    overrides = format_assignments(config.get("overrides") or {})
    if overrides:
        parts.append(f"<p>Scene overrides: <code>{html.escape(' '.join(overrides))}</code></p>")
    parts += [
        "<h2>Success</h2>",
        _summary_table(summary),
        "<h2>Outcomes</h2>",
        _outcome_table(summary),
        "<h2>Fruit per hour, pick efficiency and where the time went</h2>",
        _productivity_table(summary, results),
        "<h2>Detach modes and collateral damage</h2>",
        _damage_table(summary),
        _img(summary_figure(summary, results), "outcomes and cycle times"),
        "<h2>The cycle against its bound (medians over the successful trials)</h2>",
        _bound_table(results),
        "<h2>Trials</h2>",
        _trials_table(results),
        "<h2>Per-trial plots</h2>",
    ]
    for k, r in enumerate(results):
        i = int(r["trial"])
        fig = trial_figure(r)
        content = _img(fig, f"trial {i}") if fig is not None else "<p>no recording</p>"
        if r.get("error"):
            content += f"<pre>{html.escape(str(r['error']))}</pre>"
        parts.append(
            f'<details id="trial-{i}"{" open" if k == 0 else ""}><summary>trial {i}: '
            f"{html.escape(str(r.get('outcome')))}</summary>{content}</details>"
        )
    parts += [
        "<h2>Configuration</h2>",
        f"<pre>{html.escape(json.dumps(config, indent=2))}</pre>",
        "</body></html>",
    ]
    return "\n".join(parts)


def write_report(
    path: str | Path, summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]]
) -> Path:
    """Write :func:`build_report` to ``path`` (atomically) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(build_report(summary, results), encoding="utf-8")
    os.replace(tmp, path)
    return path
