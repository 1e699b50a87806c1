"""``locoharv bench``: the twin's, the planner's, the perception's and the map's speed."""

from __future__ import annotations

import argparse

from locoharv.cli import common

__all__ = [
    "add_parser",
    "cmd_bench_mapping",
    "cmd_bench_perception",
    "cmd_bench_planning",
    "cmd_bench_sim",
]


def add_parser(subparsers: common.Subparsers) -> None:
    """Add ``bench sim``, ``bench planning``, ``bench perception`` and ``bench mapping``."""
    bench = common.add_group(subparsers, "bench", help="benchmarks")
    p = bench.add_parser("sim", help="physics real-time factor and camera frame times")
    common.add_scene_option(p)
    common.add_seed_option(p, "world seed")
    p.add_argument(
        "--seconds", type=common.positive_float, default=5.0, help="simulated seconds to time"
    )
    p.add_argument(
        "--frames", type=common.positive_int, default=30, help="frames per render timing"
    )
    common.add_json_option(p)
    p.set_defaults(func=cmd_bench_sim)
    p = bench.add_parser("planning", help="IK, dual-arm plan, NBV and collision-check speed")
    p.add_argument(
        "--targets", type=common.positive_int, default=1000, help="reachable targets (both arms)"
    )
    p.add_argument(
        "--nbv-targets", type=common.positive_int, default=200, help="fruit positions for NBV"
    )
    common.add_seed_option(p, "sampling seed")
    p.add_argument("--no-drake", action="store_true", help="skip the Drake comparison")
    p.add_argument(
        "--peers",
        default=None,
        help="IK peers to compare, comma-separated: drake, mink, tracik (default all; "
        "'none' for none)",
    )
    p.add_argument(
        "--ik-budget-ms",
        type=common.positive_float,
        default=None,
        help="per-target time budget of the IK peers, restarts included [ms] (default 20)",
    )
    common.add_json_option(p)
    p.set_defaults(func=cmd_bench_planning)
    p = bench.add_parser("perception", help="detector and pose pipeline time per frame")
    p.add_argument("--frames", type=common.positive_int, default=100, help="frames to time")
    common.add_model_option(p)
    common.add_json_option(p)
    p.set_defaults(func=cmd_bench_perception)
    p = bench.add_parser("mapping", help="OctoMap against the voxel map on the same twin scans")
    common.add_scene_option(p)
    common.add_seed_option(p, "world seed")
    p.add_argument(
        "--package",
        choices=("pyoctomap", "octomap"),
        default=None,
        help="OctoMap binding (octomap: octomap-python); default: the first installed",
    )
    p.add_argument("--repeats", type=common.positive_int, default=3, help="timed insert sequences")
    p.add_argument(
        "--queries", type=common.positive_int, default=10_000, help="random query points"
    )
    p.add_argument(
        "--configurations",
        type=common.positive_int,
        default=50,
        help="arm configurations whose collision probes are queried",
    )
    common.add_json_option(p)
    p.set_defaults(func=cmd_bench_mapping)


def cmd_bench_sim(args: argparse.Namespace) -> int:
    """Time the physics and the wrist camera of a twin world."""
    common.use_offscreen_gl()
    common.check_scene(args.scene)
    common.check_out_file(args.json, "--json")
    from locoharv.experiments.bench_sim import benchmark_sim

    console = common.rich_console()
    with console.status(f"measuring the {args.scene} twin"):
        result = benchmark_sim(
            scene=args.scene, seed=args.seed, sim_seconds=args.seconds, frames=args.frames
        )
    common.write_json(args.json, result)
    table = common.results_table(
        f"bench sim ({args.scene}, seed {args.seed})", ("metric", "value", "goal")
    )
    table.add_row("physics real-time factor", f"{result['physics_real_time_factor']:.1f}x", ">= 5x")
    table.add_row("physics steps/s", f"{result['physics_steps_per_s']:.0f}", "")
    table.add_row("rgb 640x480 [ms]", f"{result['rgb_ms']:.1f}", "")
    table.add_row("depth 640x480 [ms]", f"{result['depth_ms']:.1f}", "")
    table.add_row("rgb + depth [ms]", f"{result['rgb_ms'] + result['depth_ms']:.1f}", "<= 100")
    console.print(table)
    return 0


def _check_peers(text: str | None) -> tuple[str, ...] | None:
    """The ``--peers`` option: None for the default, each name one of ``bench_peers.PEERS``."""
    if text is None:
        return None
    from locoharv.errors import UnknownNameError
    from locoharv.experiments.bench_peers import PEERS

    names = common.split_names(text)
    if names == ("none",):
        return ()
    for name in names:
        if name not in PEERS:
            raise UnknownNameError("IK peer", name, PEERS)
    return names


def cmd_bench_planning(args: argparse.Namespace) -> int:
    """Time IK, the dual-arm plan, NBV and the collision check, and the IK peers if installed."""
    common.check_out_file(args.json, "--json")
    peers = _check_peers(args.peers)
    from rich import box
    from rich.markup import escape
    from rich.progress import Progress

    from locoharv.experiments.bench_peers import (
        IK_BUDGET_MS,
        PEER_COLUMNS,
        peer_notes,
        peer_rows,
    )
    from locoharv.experiments.bench_planning import benchmark_planning

    budget = IK_BUDGET_MS if args.ik_budget_ms is None else args.ik_budget_ms
    console = common.rich_console()
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("planning benchmark", total=1.0)

        def progress(stage: str, fraction: float) -> None:
            bar.update(task, completed=fraction, description=stage)

        result = benchmark_planning(
            targets=args.targets,
            seed=args.seed,
            nbv_targets=args.nbv_targets,
            with_drake=not args.no_drake,
            progress=progress,
            peers=peers,
            ik_budget_ms=budget,
        )
    common.write_json(args.json, result)
    table = common.results_table(
        f"bench planning ({args.targets} targets, seed {args.seed})",
        ("metric", "median [ms]", "p95 [ms]", "success", "goal"),
    )
    goals = {
        "ik": "<= 0.5 ms, >= 99.5 %",
        "dual_arm_plan": "<= 20 ms, >= 99 %",
        "nbv": "<= 50 ms",
        "drake_ik": "bent start, restarts",
    }
    goals["ik_without_collision_check"] = "same problem as Drake's"
    for key in ("ik", "ik_without_collision_check", "dual_arm_plan", "nbv", "drake_ik"):
        if key in result:
            r = result[key]
            table.add_row(
                key,
                f"{r['median_ms']:.3f}",
                f"{r.get('p95_ms', float('nan')):.3f}",
                f"{100 * r['success_rate']:.1f} %",
                goals[key],
            )
    console.print(table)
    console.print(
        f"collision check: {result['collision_check_us']:.1f} µs (median); "
        f"false success on unreachable targets: "
        f"{result['unreachable_false_success_rate']:.3f}"
    )
    if "speedup_vs_drake" in result:
        console.print(
            "speed-up vs Drake's InverseKinematics (bent start, restarts): "
            f"{result['speedup_vs_drake']:.1f}x (goal >= 5x)"
        )
    if "peers" in result:
        peer_table = common.results_table(
            f"IK peers: same {args.targets} targets, 1 mm / 1°, "
            f"{result['peer_problems']['budget_ms']:g} ms budget",
            PEER_COLUMNS,
        )
        peer_table.box = box.SIMPLE_HEAD
        peer_table.padding = (0, 0, 0, 1)  # 10 columns in 80 characters
        peer_table.show_edge = False
        for row in peer_rows(result):
            peer_table.add_row(*(escape(cell) for cell in row))
        console.print(peer_table)
        for line in peer_notes(result):
            console.print(line, markup=False)
    return 0


def cmd_bench_perception(args: argparse.Namespace) -> int:
    """Time the detector and the pose pipeline on rendered frames (one thread)."""
    common.single_thread_blas()
    common.use_offscreen_gl()
    common.check_out_file(args.json, "--json")
    from locoharv.experiments.eval_perception import benchmark_perception, ultralytics_reference

    detector = common.load_detector(args.model)
    reference, note = ultralytics_reference(detector)
    result = benchmark_perception(detector, frames=args.frames, ultralytics_model=reference)
    if note:
        result["ultralytics_note"] = note
    common.write_json(args.json, result)
    table = common.results_table(
        f"bench perception (640x480 RGB-D, median of {args.frames}, 1 thread)",
        ("stage", "ms", "goal"),
    )
    table.add_row("detector (ONNX + NumPy decode)", f"{result['detector_ms']:.1f}", "")
    table.add_row("pipeline (after the network)", f"{result['pipeline_ms']:.1f}", "")
    table.add_row("total", f"{result['total_ms']:.1f}", "<= 40")
    if "ultralytics_ms" in result:
        table.add_row(
            "ultralytics torch predict, same model", f"{result['ultralytics_ms']:.1f}", ""
        )
        table.add_row(
            "detector speed-up vs ultralytics", f"{result['speedup_vs_ultralytics']:.1f}x", ""
        )
    console = common.rich_console()
    console.print(table)
    if note:
        console.print(note, markup=False)  # "[train]" is not a style tag
    return 0


def cmd_bench_mapping(args: argparse.Namespace) -> int:
    """Compare OctoMap (PyPI) with the voxel map on the same twin scans (one thread)."""
    common.single_thread_blas()
    common.use_offscreen_gl()
    common.check_scene(args.scene)
    common.check_out_file(args.json, "--json")
    from rich.markup import escape

    from locoharv.experiments.bench_octomap import benchmark_mapping, import_octomap, table_rows

    import_octomap(args.package)  # a missing binding names the extra before any work
    console = common.rich_console()
    with console.status(f"mapping the {args.scene} twin's scans with both maps"):
        result = benchmark_mapping(
            scene=args.scene,
            seed=args.seed,
            package=args.package,
            repeats=args.repeats,
            queries=args.queries,
            configurations=args.configurations,
        )
    common.write_json(args.json, result)
    o = result["octomap"]
    table = common.results_table(
        f"bench mapping ({args.scene}, seed {args.seed}, {result['resolution_m'] * 100:.0f} cm, "
        f"median of {args.repeats})",
        ("metric", "voxel map", f"OctoMap ({o['distribution']} {o['version']})"),
    )
    for row in table_rows(result):
        table.add_row(*(escape(cell) for cell in row))  # "[ms]" is not a style tag
    console.print(table)
    ag = result["agreement"]
    console.print(
        f"agreement over the {ag['observed_by_either']} voxels either map observed: "
        f"{100 * ag['agreement_observed']:.2f} % ({100 * ag['agreement_both_observed']:.2f} % "
        f"where both did); occupied IoU {ag['occupied_iou']:.3f}",
        markup=False,
    )
    return 0
