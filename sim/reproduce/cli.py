"""``ptca reproduce``: the paper's experiments on the simulated rig, written as a report."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ptca reproduce``."""
    p = subparsers.add_parser(
        "reproduce", help="run the paper's experiments on the simulated rig and write a report",
        description="Run the paper's experiments (Fig. 4-7 characterisation, fit and estimation, Table I "
        "tracking, Fig. 11 load perturbation) on the simulated rig through ptca's calibration, observer "
        "and controller, and write DIR/README.md (tables with the paper's numbers side by side), PNG "
        "figures and results.json. Seeded: the same seed gives the same numbers.")
    p.add_argument("-o", "--output", default="reproduction", metavar="DIR",
                   help="directory for the report (default: ./reproduction)")
    p.add_argument("--quick", action="store_true", help="shorter, coarser version (CI; about a minute)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-processes", action="store_true",
                   help="do not run the Table I force rows through the real processes (ptca sim rig + ptca actuator)")
    p.add_argument("--process-speed", type=float, default=None, metavar="X",
                   help="time scale of 'ptca sim rig' for the process rows (default 1: real time; higher is "
                   "faster but needs an idle machine)")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from actuator.errors import PtcaError
    from sim.reproduce import run

    out = Path(args.output)
    if args.process_speed is not None and not args.process_speed > 0:
        raise PtcaError(f"--process-speed must be > 0, got {args.process_speed}")
    if out.exists() and not out.is_dir():
        raise PtcaError(f"-o {out}: exists and is not a directory")
    cmd = "ptca reproduce" + (" --quick" if args.quick else "") + (f" --seed {args.seed}" if args.seed else "")
    try:
        res = run(out, quick=args.quick, seed=args.seed, progress=not args.quiet,
                  processes=not args.no_processes, process_speed=args.process_speed, command=cmd + f" -o {args.output}")
    except OSError as exc:
        raise PtcaError(f"cannot write the report to {out}: {exc.strerror or exc}") from None
    if not args.quiet:
        print(f"ptca reproduce: report in {out / 'README.md'} ({res['elapsed_s']:.1f} s)", file=sys.stderr)
    return 0 if res["finite"] else 1
