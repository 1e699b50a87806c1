"""The harvest experiment runner: N independent trials, in parallel, with a resumable record.

``run_harvest(config, trials, seed, out)`` runs ``trials`` harvest trials of one configuration
(scene, perception, attempts per fruit) and writes::

    out/
      summary.json              # rewritten atomically after every finished trial
      timing.csv                # each trial's cycle, step by step, against its bound (below)
      trials/trial_0007.json    # each trial's result, log and 10 Hz recording
      episodes/trial_0007.mcap  # each trial's episode for Foxglove (experiments/recording.py)
      report.html               # Fig. 8-style plots and the outcome table (experiments/report.py)

Determinism: trial ``i`` of a run with seed ``S`` is the call ``trial_fn(config, S, i)``, a pure
function of its arguments: the trial draws its own independent streams from the pair (the mission
trial seeds a ``numpy.random.SeedSequence([S, i])``, ``experiments.trial.trial_seeds``), so
``run_trial(config, S, i)`` alone reproduces trial ``i`` of the run. So the trials, successes and
outcomes of a seed are the same whether the trials run in this process (``workers=1``), in a pool
of spawned processes or on Ray, and whatever order they finish in. ``summary.json`` is a
function of the finished trials and the configuration alone (no timestamps, no executor), so a
resumed run ends with the same summary as an uninterrupted one.

``timing.csv``, rewritten atomically with ``summary.json``, has one row per (trial, step) of each
trial's last attempt (``TrialResult.timing``, ``experiments.cycle_bound``), in trial order:
``trial``, ``seed``, ``outcome``, ``step``, ``arm``, ``planned_s`` (the planned duration [s]),
``bound_s`` (the least time the motion could take under the actuators' limits [s]),
``executed_s`` (the time the mission took for it [s]) and ``start_time_s`` (robot time it
started [s]); a value the trial's log does not hold is an empty cell.

Interruption: each finished trial is written (``trials/trial_XXXX.json`` last, atomically, as the
marker that it is done) before the summary is rewritten, so Ctrl-C or a killed process loses
only the trials in flight. ``resume=True`` keeps the trials on disk, re-runs those that ended in
a software error (outcome ``error``) and runs the rest.

Lost workers: a worker process that dies mid-trial (out of memory, a lost node, a crash in
native code) costs that trial alone: it runs again in a new worker, up to ``TRIAL_RERUNS``
times, then is recorded as ``error`` ("worker died N times"); the other trials run on
undisturbed (``experiments.workers``, where the trials execute). A re-run gives the result an
undisturbed run gives (the trial is a pure function of its arguments); the result carries
``reruns`` (only when > 0) and ``summary.json`` the run's total ``reruns``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import os
import shutil
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypedDict

import numpy as np

from locoharv.errors import ConfigError, LocoHarvError
from locoharv.experiments.stats import wilson_interval
from locoharv.experiments.workers import (
    OUTCOME_ERROR,
    TRIAL_RERUNS,
    TrialFn,
    jsonable,
    result_dict,
    run_inline,
    run_pool,
    run_ray,
)

__all__ = [
    "OUTCOME_ERROR",
    "OUTCOME_SUCCESS",
    "REQUIRED_RESULT_KEYS",
    "TIMING_COLUMNS",
    "TRIAL_RERUNS",
    "ConfigFn",
    "HarvestRun",
    "ProgressFn",
    "RunOptions",
    "TrialFn",
    "load_trials",
    "run_harvest",
    "summarize",
    "timing_rows",
    "trial_config",
]

logger = logging.getLogger(__name__)

_result_dict = result_dict  # the name the tests import

# Builds a trial config: (scene, perception, attempts, scene overrides) -> TrialConfig.
ConfigFn = Callable[[str, str, int, Mapping[str, Any]], Any]
# Progress: (the summary so far, the trial just finished or None at the start).
ProgressFn = Callable[[Mapping[str, Any], Mapping[str, Any] | None], None]

OUTCOME_SUCCESS = "success"
REQUIRED_RESULT_KEYS: tuple[str, ...] = (
    "trial",
    "seed",
    "outcome",
    "success",
    "attempts",
    "cycle_time_s",
    "sim_time_s",
    "wall_time_s",
)
_CYCLE_PERCENTILE = 90.0
_BOUND_PERCENTILE = 95.0
_SECONDS_PER_HOUR = 3600.0
# timing.csv's columns (module docstring): the trial's, then a StepTiming's.
TIMING_COLUMNS: tuple[str, ...] = (
    "trial",
    "seed",
    "outcome",
    "step",
    "arm",
    "planned_s",
    "bound_s",
    "executed_s",
    "start_time_s",
)


class RunOptions(TypedDict, total=False):
    """How :func:`run_harvest` runs the trials, never what they compute: its keyword arguments
    ``workers``, ``executor``, ``address``, ``resume`` and ``overwrite`` (documented there),
    which the experiments of several runs (paper, sensitivity) pass on to each of their runs."""

    workers: int | None
    executor: Literal["process", "ray"]
    address: str | None
    resume: bool
    overwrite: bool


@dataclass(frozen=True)
class HarvestRun:
    """What a finished (or interrupted) run left in its folder.

    Attributes:
        out: the run folder.
        summary: the content of ``summary.json``.
        results: the trial results (JSON form), by trial index.
        report: ``report.html``, or None when no report was written.
    """

    out: Path
    summary: dict[str, Any]
    results: tuple[dict[str, Any], ...]
    report: Path | None


def trial_config(
    scene: str,
    perception: str,
    attempts: int = 1,
    overrides: Mapping[str, Any] | None = None,
    *,
    detector_model: str | None = None,
    world: str | None = None,
    method: str | None = None,
) -> Any:
    """The mission trial's ``TrialConfig`` (imported lazily, it pulls in the whole twin).

    Args:
        scene: scene name or YAML path.
        perception: ``mocap`` (lab truth with noise) or ``camera`` (wrist RGB-D perception).
        attempts: attempts per fruit.
        overrides: nested scene overrides for ``load_scene`` (sensitivity sweeps).
        detector_model: ``camera``'s ONNX model (None: the shipped one) or ``truth-masks``.
        world: the planner's world, ``twin`` or ``sensed`` (None: ``TrialConfig``'s default).
        method: the harvesting method, ``locoharv`` or ``paper`` (None: ``locoharv``).

    Raises:
        LocoHarvError: overrides were given but ``TrialConfig`` takes none.
    """
    from locoharv.experiments.trial import TrialConfig

    kwargs: dict[str, Any] = {"scene": scene, "perception": perception, "attempts": attempts}
    if detector_model is not None:
        kwargs["detector_model"] = detector_model
    if world is not None:
        kwargs["world"] = world
    if method is not None:
        kwargs["method"] = method
    if overrides:
        if "overrides" not in {f.name for f in dataclasses.fields(TrialConfig)}:
            raise LocoHarvError(
                "scene overrides need TrialConfig(overrides=...), which this TrialConfig lacks"
            )
        kwargs["overrides"] = dict(overrides)
    return TrialConfig(**kwargs)


# ------------------------------------------------------------------------------- results
def _check_result(result: Mapping[str, Any], seed: int) -> None:
    missing = [k for k in REQUIRED_RESULT_KEYS if k not in result]
    if missing:
        raise LocoHarvError(f"trial result lacks {', '.join(missing)}")
    if int(result["seed"]) != seed:
        raise LocoHarvError(
            f"trial {result['trial']} ran with seed {result['seed']}, not the run's seed {seed}"
        )


def summarize(
    results: Iterable[Mapping[str, Any]], config: Mapping[str, Any], trials_planned: int
) -> dict[str, Any]:
    """The run's summary from its finished trials.

    ``successes``, ``success_rate``, ``wilson_95`` and ``outcomes`` are by the strict scoring
    (``experiments.scoring``), ``lenient`` holds the same four by the scoring before it (a
    trial without ``outcome_lenient``, such as an ``error``, counts with its ``outcome``).
    ``detach_modes`` counts the load that broke every weld, ``collateral`` the other fruit
    damaged (``experiments.scoring``: ``detach_mode_counts``, ``collateral_totals``);
    ``detector`` is what the
    trials' camera perception ran (one record, a list if the trials differ, None for none).
    ``cycle_time_s`` is over successful trials (simulated seconds from NBV start to fruit held
    and arms folded); ``attempts_per_success`` is all attempts made over all trials divided by
    the successes; ``real_time_factor`` is total simulated over total wall time of the trials;
    ``reruns`` is how many times the runner ran a trial again because its worker process died
    (the trials' ``reruns``). ``cycle_over_bound`` and ``cycle_bound_s`` are the median, 95th
    percentile and count (``n``) over successful trials of each trial's cycle over its physical
    bound and of that bound [1, s] (``experiments.cycle_bound``; trials without one skipped).
    ``cpu_time_s`` is the trials' CPU time summed (``TrialResult.cpu_time_s``) and
    ``trials_per_cpu_hour`` is 3600 times the trials that report a CPU time over their sum (a
    trial whose worker died, or a result written before CPU time was kept, reports none and
    counts in neither). ``fruit_per_hour``, ``pick_efficiency`` (``reachable``, ``all``),
    ``collateral_per_fruit``, ``time_split_s`` and ``fruit_harvested`` are the run's
    productivity (``experiments.productivity``; a single-fruit trial harvests one fruit when it
    succeeds, and reports no reachable fruit). Quantities without data (no trial, no success)
    are None.

    Args:
        results: finished trials (JSON form).
        config: the run's configuration, stored under ``config``.
        trials_planned: the number of trials the run asked for.
    """
    # Imported here: the runner's module stays light for the CLI (scoring pulls in the twin).
    from locoharv.experiments.productivity import productivity
    from locoharv.experiments.scoring import collateral_totals, detach_mode_counts

    rows = sorted(results, key=lambda r: int(r["trial"]))
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lenient = {
        "trials": n,
        **_rates(
            [str(r.get("outcome_lenient") or r["outcome"]) for r in rows],
            sum(bool(r.get("success_lenient", r["success"])) for r in rows),
        ),
    }
    cycles = [
        float(r["cycle_time_s"]) for r in rows if r["success"] and r["cycle_time_s"] is not None
    ]
    attempts = sum(int(r["attempts"]) for r in rows)
    cpu = [float(r["cpu_time_s"]) for r in rows if r.get("cpu_time_s") is not None]
    cpu_s = float(sum(cpu))
    sim_s = float(sum(float(r["sim_time_s"] or 0.0) for r in rows))
    wall_s = float(sum(float(r["wall_time_s"] or 0.0) for r in rows))
    return {
        "trials": n,
        # The harvesting method of the trials (``TrialConfig.method``; a config without one,
        # such as a test's stand-in, records None).
        "method": config.get("method"),
        **_rates([str(r["outcome"]) for r in rows], k),
        "lenient": lenient,
        "detach_modes": detach_mode_counts(rows),
        "collateral": collateral_totals(rows),
        "detector": _detector(rows),
        "cycle_time_s": {
            "median": float(np.median(cycles)) if cycles else None,
            "p90": float(np.percentile(cycles, _CYCLE_PERCENTILE)) if cycles else None,
        },
        "cycle_over_bound": _spread(rows, "cycle_over_bound"),
        "cycle_bound_s": _spread(rows, "cycle_bound_s"),
        "attempts_per_success": attempts / k if k else None,
        "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
        "sim_time_s": sim_s,
        "wall_time_s": wall_s,
        "cpu_time_s": cpu_s if cpu else None,
        "trials_per_cpu_hour": _SECONDS_PER_HOUR * len(cpu) / cpu_s if cpu_s > 0 else None,
        "reruns": sum(int(r.get("reruns", 0)) for r in rows),
        **productivity(rows),
        "trials_planned": trials_planned,
        "complete": n >= trials_planned,
        "config": dict(config),
    }


def _spread(rows: Sequence[Mapping[str, Any]], key: str) -> dict[str, Any]:
    """``median``, ``p95`` and ``n`` of ``key`` over the successful trials that have it
    (median and p95 None when none do)."""
    values = [float(r[key]) for r in rows if r["success"] and r.get(key) is not None]
    return {
        "median": float(np.median(values)) if values else None,
        "p95": float(np.percentile(values, _BOUND_PERCENTILE)) if values else None,
        "n": len(values),
    }


def _rates(outcomes: Sequence[str], successes: int) -> dict[str, Any]:
    """``successes``, ``success_rate``, ``wilson_95`` and ``outcomes`` (the count per code:
    success first, then by frequency, then by name: a deterministic, readable order)."""
    n = len(outcomes)
    lo, hi = wilson_interval(successes, n)
    counts = Counter(outcomes)
    order = sorted(counts, key=lambda c: (c != OUTCOME_SUCCESS, -counts[c], c))
    return {
        "successes": successes,
        "success_rate": successes / n if n else None,
        "wilson_95": [lo, hi],
        "outcomes": {c: counts[c] for c in order},
    }


def _detector(rows: Sequence[Mapping[str, Any]]) -> Any:
    """The trials' detector record: the one they share, a list when they differ (a run
    resumed with another model file), None when no trial ran one (``mocap``)."""
    seen: list[Any] = []
    for r in rows:
        d = r.get("detector")
        if d is not None and d not in seen:
            seen.append(d)
    if not seen:
        return None
    return seen[0] if len(seen) == 1 else seen


# ------------------------------------------------------------------------------- files
def _write_json(path: Path, payload: Any) -> None:
    """Write JSON atomically: a temporary file in the same folder, renamed into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # A per-process name in the same folder (os.replace is atomic within a file system); open()
    # keeps the user's umask, which tempfile's private 0600 files would not.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(payload, f, indent=1)
        f.write("\n")
    os.replace(tmp, path)


def timing_rows(results: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``timing.csv``'s rows (module docstring): each trial's steps, in trial order."""
    rows: list[dict[str, Any]] = []
    for r in sorted(results, key=lambda r: int(r["trial"])):
        for step in r.get("timing") or ():
            rows.append({"trial": r["trial"], "seed": r["seed"], "outcome": r["outcome"], **step})
    return rows


def _write_timing(path: Path, results: Iterable[Mapping[str, Any]]) -> None:
    """Write ``timing.csv`` atomically, as :func:`_write_json` does."""
    buffer = io.StringIO()
    writer = csv.DictWriter(
        buffer, fieldnames=TIMING_COLUMNS, extrasaction="ignore", lineterminator="\n"
    )
    writer.writeheader()
    writer.writerows(timing_rows(results))  # None is written as an empty cell
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(buffer.getvalue(), encoding="utf-8")
    os.replace(tmp, path)


def _write_summary(
    out: Path, summary: Mapping[str, Any], results: Iterable[Mapping[str, Any]]
) -> None:
    """``summary.json`` and ``timing.csv``, each rewritten atomically."""
    _write_json(out / "summary.json", summary)
    _write_timing(out / "timing.csv", results)


def _trial_path(out: Path, trial: int) -> Path:
    return out / "trials" / f"trial_{trial:04d}.json"


def _episode_path(out: Path, trial: int) -> Path:
    return out / "episodes" / f"trial_{trial:04d}.mcap"


def load_trials(out: str | Path) -> dict[int, dict[str, Any]]:
    """The finished trials of a run folder, by index (unreadable files are skipped, logged)."""
    found: dict[int, dict[str, Any]] = {}
    for path in sorted((Path(out) / "trials").glob("trial_*.json")):
        try:
            result = json.loads(path.read_text())
            found[int(result["trial"])] = result
        except (OSError, ValueError, KeyError, TypeError) as exc:
            logger.warning("ignoring %s: %s", path, exc)
    return found


def _config_dict(config: Any, trials: int, seed: int) -> dict[str, Any]:
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        fields = dataclasses.asdict(config)
    elif isinstance(config, Mapping):
        fields = dict(config)
    else:
        raise TypeError(f"a trial config must be a dataclass or a mapping, not {type(config)}")
    return {**jsonable(fields), "trials": trials, "seed": seed}


def _prepare(out: Path, config: dict[str, Any], resume: bool, overwrite: bool) -> None:
    existing = sorted((out / "trials").glob("trial_*.json"))
    if resume:
        summary = out / "summary.json"
        if summary.is_file():
            old = json.loads(summary.read_text()).get("config", {})
            # More (or fewer) trials extend (or cut) a run; anything else is another experiment.
            diff = sorted(
                k for k in set(old) | set(config) if k != "trials" and old.get(k) != config.get(k)
            )
            if diff:
                raise ConfigError(
                    f"{out} holds a run with a different {', '.join(diff)}; "
                    "resume it with the same options or choose another --out"
                )
        return
    if existing and not overwrite:
        raise LocoHarvError(
            f"{out} already holds {len(existing)} trial(s): pass --resume to continue that run, "
            "--overwrite to replace it, or choose another --out"
        )
    for sub in ("trials", "episodes"):
        shutil.rmtree(out / sub, ignore_errors=True)
    for name in ("summary.json", "timing.csv", "report.html"):
        (out / name).unlink(missing_ok=True)


# ----------------------------------------------------------------------------- executors
def run_harvest(
    config: Any,
    trials: int,
    seed: int,
    out: str | Path,
    *,
    workers: int | None = None,
    executor: Literal["process", "ray"] = "process",
    address: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    report: bool = True,
    trial_fn: TrialFn | None = None,
    progress: ProgressFn | None = None,
    episode_encoding: Literal["ros2", "json"] = "ros2",
) -> HarvestRun:
    """Run ``trials`` harvest trials and record them in ``out`` (layout in the module docstring).

    Args:
        config: the trial configuration (``TrialConfig``, see :func:`trial_config`); a frozen
            dataclass or mapping, pickled to the workers and stored in ``summary.json``.
        trials: number of trials.
        seed: the run's seed (``>= 0``); trial ``i`` is ``trial_fn(config, seed, i)``.
        out: the run folder.
        workers: parallel trials (default: ``min(trials to run, CPU cores)``); 1 runs them in
            this process. With Ray, the CPUs of a local instance this call starts.
        executor: ``process`` (a pool of spawned processes) or ``ray``.
        address: Ray cluster address (default: a running instance, else a new local one).
        resume: keep the finished trials in ``out`` and run only the missing ones.
        overwrite: replace a previous run in ``out`` (otherwise a folder holding trials needs
            ``resume``). :class:`RunOptions` names these five, ``workers`` to ``overwrite``,
            for the experiments that pass them on.
        report: write ``report.html`` at the end.
        trial_fn: the trial (default: ``locoharv.experiments.trial.run_trial``), a pure function
            of ``(config, seed, trial index)`` whose result has ``seed`` = the run's seed; it
            must be importable by module path in worker processes.
        progress: called once at the start and after every finished trial.
        episode_encoding: the episodes' messages: ``ros2`` (CDR, ROS 2 types) or ``json``
            (``experiments.recording``).

    Returns:
        The summary and the results. A trial whose worker process died is run again in a new
        worker, up to ``TRIAL_RERUNS`` times, then recorded as ``error`` (module docstring,
        "Lost workers"); the run goes on. On KeyboardInterrupt the finished trials, the summary
        and the report are written and the interrupt is re-raised.

    Raises:
        LocoHarvError: ``out`` holds another run, or a trial result is malformed.
        ConfigError: resuming with a different configuration.
        MissingExtraError: ``executor="ray"`` without Ray installed.
    """
    if trials < 0 or seed < 0:
        raise ValueError(f"trials and seed must be >= 0, got {trials} and {seed}")
    if executor not in ("process", "ray"):
        raise LocoHarvError(f"unknown executor {executor!r}; available: process, ray")
    out = Path(out)
    cfg = _config_dict(config, trials, seed)
    _prepare(out, cfg, resume, overwrite)
    results: dict[int, dict[str, Any]] = {}
    if resume:
        kept = load_trials(out)
        results = {i: r for i, r in kept.items() if i < trials and r["outcome"] != OUTCOME_ERROR}
        logger.info("resuming %s: %d of %d trials done", out, len(results), trials)
    todo = [i for i in range(trials) if i not in results]
    summary = summarize(results.values(), cfg, trials)
    _write_summary(out, summary, results.values())
    if progress is not None:
        progress(summary, None)

    def finished(result: dict[str, Any]) -> None:
        _check_result(result, seed)
        i = int(result["trial"])
        from locoharv.experiments.recording import write_episode

        write_episode(_episode_path(out, i), result, episode_encoding)
        # The recorder's camera frames and scans (bytes) live in the episode alone.
        (result.get("recording") or {}).pop("captures", None)
        _write_json(_trial_path(out, i), result)  # last: the marker that trial i is done
        results[i] = result
        now = summarize(results.values(), cfg, trials)
        _write_summary(out, now, results.values())
        logger.info("trial %d: %s", i, result["outcome"])
        if progress is not None:
            progress(now, result)

    n_workers = max(1, min(len(todo), os.cpu_count() or 1) if workers is None else workers)
    try:
        if not todo:
            pass
        elif executor == "ray":
            run_ray(trial_fn, config, seed, todo, workers, address, finished)
        elif n_workers == 1:
            run_inline(trial_fn, config, seed, todo, finished)
        else:
            run_pool(trial_fn, config, seed, todo, n_workers, finished)
    finally:
        ordered = tuple(results[i] for i in sorted(results))
        summary = summarize(ordered, cfg, trials)
        _write_summary(out, summary, ordered)
        report_path = None
        if report:
            from locoharv.experiments.report import write_report

            report_path = write_report(out / "report.html", summary, ordered)
    return HarvestRun(out=out, summary=summary, results=ordered, report=report_path)
