"""Benchmarks (not timed tests)."""


def add_size_options(ap, quick_help: str) -> None:
    """The cube-size options the sweeps share: --quick, --sizes N..., --hours H... ."""
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--hours", type=float, nargs="+", default=None,
                    help="hours per size (one value: all sizes)")


def sizes_and_hours(args, *, quick: tuple, full: tuple) -> tuple[list, list]:
    """(sizes, hours per size) from add_size_options' arguments; ``quick`` / ``full`` are the
    defaults as (sizes, [hours])."""
    sizes, hours = quick if args.quick else full
    sizes, hours = args.sizes or list(sizes), args.hours or list(hours)
    if len(hours) == 1:
        hours = hours * len(sizes)
    return sizes, hours
