"""``locoharv twin``: the MuJoCo digital twin (its joints, a wrist-camera render, the viewer,
its export as URDF and MJCF)."""

from __future__ import annotations

import argparse
import os

from locoharv.cli import common
from locoharv.errors import LocoHarvError

__all__ = ["add_parser", "cmd_twin_export", "cmd_twin_info", "cmd_twin_render", "cmd_twin_view"]

# The formats ``twin export`` writes (``robot.export``, which the parser does not import).
EXPORT_FORMATS = ("urdf", "mjcf")


def add_parser(subparsers: common.Subparsers) -> None:
    """Add ``twin info``, ``twin render``, ``twin view`` and ``twin export``."""
    twin = common.add_group(subparsers, "twin", help="the MuJoCo digital twin of LocoHarv-3")
    p = twin.add_parser("info", help="DoF, joint limits, torques and masses")
    common.add_json_option(p, help="also write the summary as JSON (- = stdout)")
    p.set_defaults(func=cmd_twin_info)
    p = twin.add_parser("render", help="render the wrist RGB-D camera framing a fruit")
    common.add_scene_option(p, help="scene name or YAML path (lab, orchard)")
    common.add_seed_option(p, "world seed")
    p.add_argument(
        "--fruit",
        type=common.non_negative_int,
        default=None,
        help="index of the fruit to frame (default: the least hidden nearby fruit)",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=cmd_twin_render)
    p = twin.add_parser("view", help="open MuJoCo's interactive viewer (needs a display)")
    common.add_scene_option(p)
    common.add_seed_option(p, "world seed")
    p.set_defaults(func=cmd_twin_view)
    p = twin.add_parser("export", help="write LocoHarv-3 as URDF or standalone MJCF")
    p.add_argument("--format", required=True, choices=EXPORT_FORMATS, help="file format")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=cmd_twin_export)


def cmd_twin_info(args: argparse.Namespace) -> int:
    """Print the twin's joints, limits and masses (and write them as JSON with ``--json``)."""
    common.check_out_file(args.json, "--json")
    from rich.table import Table

    from locoharv.robot.info import describe_twin

    info = describe_twin()
    common.write_json(args.json, info)
    if args.json == "-":
        return 0
    console = common.rich_console()
    table = Table(title="LocoHarv-3 joints", show_lines=False)
    for col in (
        "arm",
        "joint",
        "lower [rad]",
        "upper [rad]",
        "torque [N·m]",
        "speed [rad/s]",
        "link mass [kg]",
    ):
        table.add_column(col, justify="right" if "[" in col else "left")
    for arm, desc in info["arms"].items():
        for row in desc["joints"]:
            table.add_row(
                arm,
                row["name"],
                f"{row['lower_rad']:+.3f}",
                f"{row['upper_rad']:+.3f}",
                f"{row['torque_limit_nm']:.1f}",
                f"{row['velocity_limit_rad_s']:.2f}",
                f"{row['link_mass_kg']:.3f}",
            )
    console.print(table)
    summary = Table(title="Arms", show_header=True)
    for col in ("arm", "DoF", "end-effector DoF", "end-effector"):
        summary.add_column(col)
    for arm, desc in info["arms"].items():
        summary.add_row(
            arm, str(desc["dof"]), str(desc.get("gripper_dof", 0)), desc["end_effector"]
        )
    console.print(summary)
    console.print(
        f"dual-arm mass: [bold]{info['dual_arm_mass_kg']:.3f} kg[/] "
        f"(paper: {info['dual_arm_mass_target_kg']} kg; Spot hand payload "
        f"{info['spot_hand_payload_kg']} kg)"
    )
    return 0


def cmd_twin_render(args: argparse.Namespace) -> int:
    """Render the wrist RGB-D frame of one fruit and an overview into ``--out``."""
    common.use_offscreen_gl()
    scene = common.check_scene(args.scene)
    out = common.check_out_dir(args.out)
    import numpy as np

    from locoharv.sim.simulator import Simulator
    from locoharv.sim.snapshot import take_snapshot, write_snapshot
    from locoharv.sim.world import build_world

    console = common.rich_console()
    with console.status(f"building the {args.scene} world (seed {args.seed})"):
        world = build_world(scene, args.seed)
        common.check_fruit_index(
            args.fruit, len(world.fruits), f"the {scene.name} world (seed {args.seed})"
        )
        sim = Simulator(world)
    with console.status("posing the robot and rendering"):
        snap = take_snapshot(sim, np.random.default_rng(args.seed), fruit=args.fruit)
        paths = write_snapshot(snap, out)
    seen = np.unique(snap.frame.segmentation)
    console.print(
        f"[bold]{world.scene.name}[/] seed {args.seed}: {len(world.fruits)} fruit, "
        f"{len(seen[seen > 0])} in view of the wrist camera"
    )
    for p in paths:
        console.print(f"  wrote {p}")
    return 0


def cmd_twin_view(args: argparse.Namespace) -> int:
    """Open MuJoCo's interactive viewer on the world (needs a display)."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise LocoHarvError(
            "no display: `locoharv twin view` opens MuJoCo's interactive viewer "
            "and needs one; use `locoharv twin render` for images instead"
        )
    scene = common.check_scene(args.scene)
    import mujoco.viewer

    from locoharv.sim.simulator import Simulator
    from locoharv.sim.world import build_world

    world = build_world(scene, args.seed)
    sim = Simulator(world)
    mujoco.viewer.launch(sim.model, sim.data)
    return 0


def cmd_twin_export(args: argparse.Namespace) -> int:
    """Write the twin's robot as ``locoharv3.urdf`` or ``locoharv3.xml`` into ``--out``."""
    out = common.check_out_dir(args.out)
    from locoharv.robot.export import export_mjcf, export_urdf

    path = export_urdf(out) if args.format == "urdf" else export_mjcf(out)
    common.rich_console().print(f"wrote {path}")
    return 0
