"""``mvfm sim``: look at the embedded simulator (render sheets, oracle walks, room lists, episode sets)."""

from __future__ import annotations

import argparse
import os

from mvfm.commands import deprecated_alias


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the embedded ProcRoom simulator: render, walk, rooms, episodes")
    s = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)

    r = s.add_parser("render", help="PNG sheet of RGB, depth, semantic, instances and the top-down map")
    r.add_argument("room", help="room id, e.g. kitchen_07 (`mvfm sim rooms` lists them)")
    r.add_argument("--seed", type=int, default=0, help="episode seed (arrangement, target, start)")
    r.add_argument("--frame-size-px", type=int, default=300, help="frame height and width in pixels")
    deprecated_alias(r, "--size", "--frame-size-px")
    r.add_argument("--target", default=None, help="target class (default: sampled)")
    r.add_argument("--out", default=None, help="PNG path (default outputs/sim/<room>_<seed>.png)")
    r.set_defaults(handler=_render)

    w = s.add_parser("walk", help="follow the oracle to a target; write the frames (each captioned with its step and "
                     "action), an mp4 and the map")
    w.add_argument("room", help="room id, e.g. bedroom_03 (`mvfm sim rooms` lists them)")
    w.add_argument("--target", default=None, help="target class (default: sampled)")
    w.add_argument("--seed", type=int, default=0, help="episode seed (arrangement, target, start)")
    w.add_argument("--frame-size-px", type=int, default=300, help="frame height and width in pixels")
    deprecated_alias(w, "--size", "--frame-size-px")
    w.add_argument("--fps", type=int, default=5, help="frames per second of the mp4")
    w.add_argument("--out", default=None, help="folder (default outputs/sim/walk_<room>_<seed>)")
    w.set_defaults(handler=_walk)

    ro = s.add_parser("rooms", help="list the floor plans of a split")
    ro.add_argument("--split", default="all", choices=["train", "val", "test", "all"], help="which floor plans")
    ro.set_defaults(handler=_rooms)

    e = s.add_parser(
        "episodes", help="generate an episode file: a split's fixed evaluation set, or episodes in given rooms",
        description="Generate episodes deterministically and write them to --out, which is required: the episode\n"
        "sets shipped inside the package (mvfm/envs/procroom/data/episodes_<split>.json) are never overwritten.\n"
        "`mvfm rl eval --episodes-file FILE` evaluates on such a file.",
        epilog="examples:\n"
        "  mvfm sim episodes --split val --episodes 4 --out outputs/val4.json\n"
        "  mvfm sim episodes --rooms bathroom_01 --episodes 100 --seed 7 --out outputs/seen.json\n"
        "  # in a checkout, regenerate a shipped set (a test compares it with the simulator):\n"
        "  mvfm sim episodes --split test --out mvfm/envs/procroom/data/episodes_test.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("--split", default="test", choices=["val", "test"], help="room split (default test)")
    e.add_argument("--episodes", type=int, default=None,
                   help="how many episodes (default: 1200 test, 400 val; 100 with --rooms)")
    deprecated_alias(e, "--num", "--episodes")
    e.add_argument("--seed", type=int, default=None, help="default: 0 for test, 1 for val")
    e.add_argument("--out", default=None, metavar="FILE",
                   help="episode file to write (required; never the packaged sets inside an installed package)")
    e.add_argument("--rooms", default=None, help="comma-separated room ids instead of a split (e.g. the seen rooms "
                   "of a run: kitchen_01,bathroom_01)")
    e.add_argument("--arrangements", type=int, default=1,
                   help="with --rooms: arrangements 0..N-1 (1 matches env.fixed_arrangement=true)")
    e.set_defaults(handler=_episodes)


SHEET_BYTES_PER_PX = 6
"""What ``sim render`` keeps per pixel beyond the render itself: the semantic and instance images coloured (RGB)."""


def _env(args, target, sheet: bool = False):
    from mvfm.envs.contract import validate_frame_size
    from mvfm.envs.procroom.env import ProcRoomEnv, check_frame_size

    try:
        validate_frame_size(args.frame_size_px)
    except ValueError:
        raise ValueError("--frame-size-px must be an integer of at least 16 pixels (e.g. 64, 128, 300), got "
                         f"{args.frame_size_px}") from None
    outputs = ("rgb", "depth", "semantic", "instance") if sheet else ("rgb",)
    check_frame_size(args.frame_size_px, outputs, "--frame-size-px", SHEET_BYTES_PER_PX if sheet else 0)
    env = ProcRoomEnv(rooms=[args.room], frame_size_px=args.frame_size_px, targets=[target] if target else None)
    env.reset(seed=args.seed)
    return env


def _render(args) -> int:
    from mvfm.envs.procroom.viz import render_sheet

    env = _env(args, args.target, sheet=True)
    out = args.out or os.path.join("outputs", "sim", f"{args.room}_{args.seed}.png")
    render_sheet(env, out)
    print(f"wrote {out}  (target {env.episode.target}, {env.graph.num_states} states, "
          f"{len(env.scene.positions_m)} reachable positions)")
    return 0


def _walk(args) -> int:
    import time

    from mvfm.envs.procroom.viz import walk_oracle

    env = _env(args, args.target)
    out = args.out or os.path.join("outputs", "sim", f"walk_{args.room}_{args.seed}")
    t = time.perf_counter()
    result = walk_oracle(env, out, args.fps)
    dt = time.perf_counter() - t
    print(f"oracle to {env.episode.target} in {args.room}: {result['frames'] - 1} actions, success={result['success']}, "
          f"path {result['path_length_m']:.2f} m (optimal {result['optimal_path_length_m']:.2f} m)")
    print(f"wrote {result['video']}, {result['topdown']} and {result['frames']} frames in {out} ({dt:.1f} s)")
    return 0


def _rooms(args) -> int:
    from mvfm.envs.procroom.catalog import room_ids, split_of
    from mvfm.envs.procroom.floorplan import floor_plan

    for rid in room_ids(args.split):
        plan = floor_plan(rid)
        shape = "L-shape" if plan.cut else "rectangle"
        print(f"{rid:16s} {split_of(rid):5s} {plan.width_m:.2f} x {plan.depth_m:.2f} m  {shape:9s} "
              f"{', '.join(o.category for o in plan.static)}")
    return 0


def _episodes(args) -> int:
    import time

    from mvfm.envs.procroom.episodes import DEFAULT_COUNTS, generate_episodes, write_episodes

    if not args.out:
        raise ValueError(f"mvfm sim episodes writes only to an explicit file: add --out FILE (e.g. --out "
                         f"outputs/episodes_{'rooms' if args.rooms else args.split}.json); the episode sets shipped "
                         "inside the package are never overwritten")
    from mvfm.files import check_output_file

    check_output_file(args.out, "--out", example="episodes.json")  # before minutes of sampling, not when the file is written
    num = args.episodes or DEFAULT_COUNTS[args.split]
    seed = args.seed if args.seed is not None else {"test": 0, "val": 1}[args.split]
    t = time.perf_counter()
    if args.rooms:
        from mvfm.envs.procroom.episodes import room_episodes

        rooms = [r for r in args.rooms.split(",") if r]
        eps = room_episodes(rooms, args.episodes or 100, seed=seed, arrangements=args.arrangements)
        path = write_episodes(eps, args.out, "rooms", seed)
        print(f"wrote {len(eps)} episodes in {', '.join(rooms)} to {path} in {time.perf_counter() - t:.0f} s")
        return 0
    eps = generate_episodes(args.split, num, seed=seed, progress=True)
    path = write_episodes(eps, args.out, args.split, seed)
    print(f"wrote {len(eps)} {args.split} episodes to {path} in {time.perf_counter() - t:.0f} s")
    return 0
