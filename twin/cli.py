"""The `armtwin` command line: fk, ik, plan, demo (the model and the seed's motions; in
twin/cli_maths.py), scenario and emulate. `armtwin serve` (the server) is added by
`server.cli`, which wraps this one. What a command needs is imported when it runs: `armtwin
--help` loads no numpy (70 ms, not 0.3 to 7 s on a busy machine).

Every subcommand takes --json for scripts: one JSON document on stdout, field names as in
docs/cli.md. Errors print one line on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from .arguments import Parser
from .arm.names import PROFILES, TIMINGS
from .arm.seed import SEED_PITCH
from .errors import ArmtwinError, InvalidInput


def _start(values: list[float] | None) -> tuple[float, ...] | None:
    """--start's joint angles (rad), checked against the joint limits; None: parked."""
    if values is None:
        return None
    from .description import load_model

    limits = load_model().limits
    if not all(lo <= v <= hi for v, lo, hi in zip(values, limits.lower, limits.upper,
                                                  strict=True)):
        raise InvalidInput(f"--start: 4 joint angles (rad) within the joint limits "
                           f"{limits.lower.round(3).tolist()}..{limits.upper.round(3).tolist()}, "
                           f"got {values}")
    return tuple(values)


def _scenario(args: argparse.Namespace) -> int:
    """Run a scenario file; progress on stderr, the report's summary as JSON on stdout; 0 if
    it ran to its end, 1 if not (the verdict says why)."""
    from .scenario import run

    if args.action == "sweep":
        from .sweep import parse_set, sweep

        sets = dict(parse_set(text) for text in args.sets)
        out = args.out or args.file.with_name(args.file.stem + "-sweep")
        summary = sweep(args.file, out, sets, args.workers,
                        lambda line: print(line, file=sys.stderr, flush=True))
        print((out / "sweep.md").read_text(), end="")
        print(f"best: run {summary['best']} ({summary['objective']}); in {out}")
        return 0 if summary["best"] is not None else 1
    out = args.out or args.file.with_name(args.file.stem + "-report")
    report = run(args.file, out, lambda line: print(line, file=sys.stderr, flush=True))
    print(json.dumps({k: report[k] for k in ("verdict", "pieces_done", "time_s",
                                             "picks_per_minute", "faults", "real_s",
                                             "x_real_time")} | {"report": str(out)}))
    return 0 if report["verdict"] == "done" else 1


def _emulate(args: argparse.Namespace) -> int:
    """Run the emulator in this process until SIGTERM, SIGINT or a "stop" command."""
    import gc
    import signal

    from .emulator.feeder import StreamSettings
    from .emulator.server import EMULATOR_FIFO, EMULATOR_NICE, Emulator, EmulatorSettings, Faults
    from .priority import prefer_realtime

    if not 0.0 <= args.drop <= 1.0 or not 0.0 <= args.corrupt <= 1.0 or args.latency_ms < 0:
        raise InvalidInput("--drop and --corrupt are fractions in [0, 1]; --latency-ms >= 0")
    if any(j not in (1, 2, 3, 4) for j in args.stall) or not 1 <= args.feedback_hz <= 2000:
        raise InvalidInput("--stall takes joints 1..4; --feedback-hz 1..2000")
    faults = Faults(drop=args.drop, corrupt=args.corrupt, latency_ms=args.latency_ms,
                    stalled={j - 1 for j in args.stall}, leak=args.leak,
                    estop_button=args.estop)
    parts = tuple((x, y, 0.08, 0.01) for x, y in args.part)
    try:
        stream = StreamSettings(count=args.pieces, seed=args.seed, scrap=args.scrap,
                                unknown=args.unknown, holed=args.holed)
    except ValueError as exc:
        raise InvalidInput(f"--pieces >= 0; --scrap, --unknown, --holed in [0, 1]: {exc}") \
            from None
    settings = EmulatorSettings(link=args.link, pty_file=args.pty_file, control=args.control,
                                rate_hz=args.rate, feedback_hz=args.feedback_hz, parts=parts,
                                stream=stream, line_counter=args.line_counter, seed=args.seed,
                                parent_pid=args.parent_pid, faults=faults,
                                start=_start(args.start))
    if args.firmware is not None:
        from .emulator.firmware import FirmwareEmulator

        emulator: Emulator = FirmwareEmulator(settings, args.firmware)
    else:
        emulator = Emulator(settings)
    signal.signal(signal.SIGTERM, lambda *_: emulator.stop())
    # a child of the server (--parent-pid) is stopped by the server once its API has closed
    # its clients: the terminal's Ctrl-C reaches the whole process group, and a controller
    # gone first sent every subscriber a LINK_DOWN as the server went down
    signal.signal(signal.SIGINT, signal.SIG_IGN if args.parent_pid else
                  lambda *_: emulator.stop())
    # the emulator stands in for a microcontroller that never waits for a CPU: ahead of the
    # control loop and everything else when allowed
    print(f"armtwin emulator: scheduling {prefer_realtime(EMULATOR_FIFO, EMULATOR_NICE)}",
          file=sys.stderr, flush=True)
    # what exists now lives as long as the process: out of the collector's full passes (6 ms
    # each over ~23,000 objects here, in a 1 ms period)
    gc.collect()
    gc.freeze()
    emulator.run()
    return 0


def _record(args: argparse.Namespace) -> int:
    """`armtwin record export OUT`: the record as MCAP; what it wrote, on stdout."""
    from .description import DEFAULT_URDF
    from .record.export import export, moment

    counts = export(args.data_dir / "twin.db", args.out, args.urdf or DEFAULT_URDF,
                    moment(args.since), moment(args.until))
    print(json.dumps({"out": str(args.out), "messages": counts}))
    return 0


def _parser(more: Mapping[str, str]) -> argparse.ArgumentParser:
    """The command line; `more`: further subcommands (name: help) that a wrapper handles
    (the server's), listed here so that `armtwin --help` shows them."""
    parser = Parser(
        prog="armtwin", description="The digital twin of a 4-joint suction handling robot: "
        "its kinematics, trajectories, emulator and (with serve) the server. `armtwin COMMAND "
        "--help` tells more.")
    parser.add_argument("--urdf", type=Path, help="robot description (default: the packaged "
                        "one)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, text in more.items():
        sub.add_parser(name, help=text, add_help=False)
    fk = sub.add_parser("fk", help="forward kinematics of joints Q1..Q4 (rad)")
    fk.add_argument("joints", nargs=4, metavar="Q")
    ik = sub.add_parser("ik", help="inverse kinematics of tool point X Y Z (m)")
    ik.add_argument("position", nargs=3, metavar="X")
    ik.add_argument("--pitch", type=float, help="tool pitch, rad (-1.5708: cup down); without "
                    "it, position-only numeric IK")
    ik.add_argument("--near", nargs=4, metavar="Q", help="sort by distance from these joints")
    ik.add_argument("--all", action="store_true", help="every solution, not only the best")
    ik.add_argument("--method", choices=("closed", "numeric"), default="closed")
    plan = sub.add_parser("plan", help="plan a joint or straight-line trajectory")
    plan.add_argument("kind", choices=("joint", "line"))
    plan.add_argument("--from", dest="start", nargs="+", required=True,
                      help="joint: a pose name, Q1..Q4 rad or X Y Z m (at --pitch); line: X Y "
                      "Z m")
    plan.add_argument("--to", dest="goal", nargs="+", required=True, help="as --from")
    plan.add_argument("--profile", choices=PROFILES, help="joint plans (default quintic)")
    plan.add_argument("--timing", choices=TIMINGS, help="line plans (default quintic)")
    plan.add_argument("--pitch", type=float, default=SEED_PITCH,
                      help="tool pitch for points, rad (default: cup down, -1.5708)")
    plan.add_argument("--duration", type=float, help="s; default: the shortest within limits")
    plan.add_argument("--dt", type=float, default=0.1, help="sample period, s (default 0.1)")
    plan.add_argument("--csv", metavar="FILE", help="write the samples as CSV (- : stdout)")
    sub.add_parser("demo", help="print the model and plan the seed's two motions")
    scenario = sub.add_parser("scenario", help="run a production scenario in virtual time")
    actions = scenario.add_subparsers(dest="action", required=True, metavar="ACTION")
    once = actions.add_parser("run", help="run a scenario file (TOML, twin/scenario.py; "
                              "examples in scenarios/): its record and report.json")
    once.add_argument("file", type=Path)
    once.add_argument("--out", type=Path, help="the report's folder (default: FILE without "
                      ".toml, + -report, beside it)")
    many = actions.add_parser("sweep", help="run a scenario for every combination of some "
                              "settings' values, in parallel; compare them (twin/sweep.py)")
    many.add_argument("file", type=Path)
    many.add_argument("--set", dest="sets", action="append", required=True,
                      metavar="TABLE.KEY=V1,V2", help="a setting's values (repeatable): "
                      "cell.speed=0.6,0.8,1.0")
    many.add_argument("--workers", type=int, default=2, help="runs at once (default 2)")
    many.add_argument("--out", type=Path, help="the sweep's folder (default: FILE without "
                      ".toml, + -sweep, beside it)")
    record = sub.add_parser("record", help="the twin's record: export it for Foxglove")
    exports = record.add_subparsers(dest="action", required=True, metavar="ACTION")
    mcap = exports.add_parser("export", help="write the record as MCAP (joint states, the "
                              "arm's frames, events and faults as logs, commands, motions; "
                              "the URDF attached: twin/record/export.py)")
    mcap.add_argument("out", type=Path, metavar="OUT.mcap")
    mcap.add_argument("--since", default="-inf", help="from (epoch s, or ISO 8601 such as "
                      "2026-12-24T14:00, local unless it says its zone); default: the start")
    mcap.add_argument("--until", default="inf", help="to (as --since); default: the end")
    mcap.add_argument("--data-dir", type=Path, default=Path("data"),
                      help="the server's data folder, which holds twin.db (default: data)")
    emulate = sub.add_parser("emulate", help="run the emulated controller and cell on a pty")
    emulate.add_argument("--link", type=Path, help="keep a symlink to the pty here (stable "
                         "across vanish/return, like /dev/serial/by-id)")
    emulate.add_argument("--pty-file", type=Path, help="write the pty's path to this file")
    emulate.add_argument("--control", type=Path, help="UNIX socket for run-time commands")
    emulate.add_argument("--firmware", type=Path, metavar="ELF",
                         help="run this firmware build (firmware/build/armtwin.elf, from `make "
                              "firmware`) on a simulated ATmega2560 in place of the Python "
                              "controller model")
    emulate.add_argument("--rate", type=float, default=1000.0, help="control rate, Hz")
    emulate.add_argument("--feedback-hz", type=int, default=250, help="state frames per s")
    emulate.add_argument("--drop", type=float, default=0.0, help="drop this fraction of frames")
    emulate.add_argument("--corrupt", type=float, default=0.0,
                         help="corrupt a byte in this fraction of outgoing frames")
    emulate.add_argument("--latency-ms", type=float, default=0.0, help="delay outgoing frames")
    emulate.add_argument("--stall", type=int, action="append", default=[], metavar="JOINT",
                         help="joint (1..4) that misses its steps; repeatable")
    emulate.add_argument("--leak", action="store_true", help="the vacuum leaks")
    emulate.add_argument("--estop", action="store_true", help="the e-stop button is pressed")
    emulate.add_argument("--part", type=float, nargs=2, action="append", default=[],
                         metavar=("X", "Y"), help="an 80 mm part on the belt at X Y (m)")
    emulate.add_argument("--pieces", type=int, default=0,
                         help="pieces the production line feeds while the belt indexes")
    emulate.add_argument("--scrap", type=float, default=0.3, help="fraction of scrap pieces")
    emulate.add_argument("--unknown", type=float, default=0.05,
                         help="fraction of pieces whose marking cannot be read")
    emulate.add_argument("--holed", type=float, default=0.0,
                         help="fraction of pieces with a hole under the first pick point")
    emulate.add_argument("--line-counter", type=Path, metavar="FILE",
                         help="keep the line's next piece id here: its numbering goes on "
                         "across restarts, as a real line's does (default: from 1001)")
    emulate.add_argument("--seed", type=int, default=0, help="random seed of the stream "
                         "and the fault injection")
    emulate.add_argument("--parent-pid", type=int, help="exit when this process is gone")
    emulate.add_argument("--start", type=float, nargs=4, metavar="Q",
                         help="where the arm stands at power-up, 4 joint angles (rad; default: "
                         "parked): the firmware believes it parked until it homes")
    for child in (fk, ik, plan):
        child.add_argument("--json", action="store_true", help="one JSON document on stdout")
    return parser


def main(argv: Sequence[str] | None = None, more: Mapping[str, str] | None = None) -> int:
    """Run one command; `more`: subcommands a wrapper handles, for the help only."""
    args = _parser(more or {}).parse_args(argv)
    try:
        from .description import load_model

        model = load_model(args.urdf) if args.urdf else load_model()
        if args.command == "emulate":
            return _emulate(args)
        if args.command == "scenario":
            return _scenario(args)
        if args.command == "record":
            return _record(args)
        from .cli_maths import run_maths

        return run_maths(model, args)
    except (ArmtwinError, OSError) as exc:
        print(f"armtwin: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
