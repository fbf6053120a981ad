"""``evproc simulate``: generate a simulated flight with ground truth (see docs/simulator.md)."""

from __future__ import annotations

import argparse
import dataclasses
import sys

COMMAND = "simulate"
HELP = "simulate an event recording of an LED-marked UAV with GNSS/RTK ground truth"
DESCRIPTION = (
    "Simulate a flight of an LED-marked UAV seen by a static event camera and write the event store "
    "(and optionally an EVT 3.0 RAW file) plus ground truth: camchain.yaml, marker.yaml, camera_pose.yaml, "
    "gt_world.tum, gt_camera.tum, gnss.nmea, gnss.csv, truth.yaml, visibility.csv."
)
ORDER = 5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from evproc.sim import SCENES
    from evproc.sim.trajectory import TRAJECTORY_KINDS

    parser.add_argument("scene", choices=SCENES, help="scene preset")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="recording length, s")
    parser.add_argument("--seed", type=int, default=None, help="master seed (output is a function of it)")
    parser.add_argument("--raw", action="store_true", help="also write EVT 3.0 RAW file(s)")
    parser.add_argument("--camera", choices=("pinhole", "fisheye"), default=None,
                        help="lens: pinhole or the 187-degree equidistant fisheye")
    parser.add_argument("--trajectory", choices=TRAJECTORY_KINDS, default=None, help="flight path")
    parser.add_argument("--range-m", type=float, default=None, help="distance camera -> path centre, m")
    parser.add_argument("--speed-mps", type=float, default=None, help="UAV speed, m/s")
    parser.add_argument("--baseline-m", type=float, default=None, help="stereo baseline, m")
    parser.add_argument("--ring-leds", type=int, default=None, metavar="N",
                        help="ring scene: LEDs in the ring (default 96, which stays one band; 24-32 break "
                             "into separate dots at range)")
    parser.add_argument("--rate-scale", type=float, default=None, help="multiply noise event rates (benchmarks)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from evproc.sim.run import simulate
    from evproc.sim.scenes import make_scene, ring_leds_marker

    scene = make_scene(args.scene)
    over = {}
    for arg, name in (("duration", "duration_s"), ("seed", "seed"), ("range_m", "range_m"),
                      ("baseline_m", "baseline_m"), ("rate_scale", "rate_scale")):
        if getattr(args, arg) is not None:
            over[name] = getattr(args, arg)
    if args.ring_leds is not None:
        over["marker"] = ring_leds_marker(scene, args.ring_leds)
    if args.camera is not None:
        over["camera"] = dataclasses.replace(scene.camera, lens=args.camera)
    traj = {}
    if args.trajectory is not None:
        traj["kind"] = args.trajectory
    if args.speed_mps is not None:
        traj["speed_mps"] = args.speed_mps
    if traj:
        over["trajectory"] = dataclasses.replace(scene.trajectory, **traj)
    scene = make_scene(args.scene, **over)
    result = simulate(scene, args.output, raw=args.raw, overwrite=args.overwrite,
                      progress=not args.no_progress and sys.stderr.isatty())
    print(f"{scene.name}: {sum(result.n_events)} events in {result.duration_s:.2f} s "
          f"({result.events_per_s / 1e6:.2f} M ev/s) written to {result.out_dir} in {result.wall_s:.1f} s "
          f"({result.generated_mev_per_s:.2f} M ev/s generated)")
    return 0
