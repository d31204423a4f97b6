"""The ``antisway`` command: ``antisway COMMAND [--config FILE] [--set KEY.PATH=VALUE ...]``.

Exit codes: 0 success, 2 bad usage or bad configuration (one line per problem on stderr,
no traceback), 130 interrupted; the commands' own codes otherwise. Each command loads and
validates its config before importing its module, so a bad config is reported before anything
starts and ``antisway config ...`` stays quick.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

# One BLAS thread, set before numpy loads: the nodes' matrix products are small, and
# with OpenBLAS's default (a thread per core) one waits for a descheduled helper thread
# on a loaded machine (bench/README.md: the 1 kHz step's p99 16 → 2 ms).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from antisway.config import Config, ConfigError, config_keys_markdown, dump_yaml, load_config

_REPO = Path(__file__).resolve().parents[1]
#: ``antisway run`` without ``--config``: make demo's config, paced in lockstep.
RUN_CONFIG = _REPO / "config" / "default.yaml"
#: ``antisway run`` without ``--scenario``: the single move.
RUN_SCENARIO = _REPO / "config" / "scenarios" / "single_move.yaml"


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command ``argv`` (default: sys.argv[1:]) and returns its exit code."""
    args = _parser().parse_args(argv)
    try:
        return args.handler(args)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _config(args: argparse.Namespace) -> Config:
    return load_config(args.config, args.overrides)


def _config_check(args: argparse.Namespace) -> int:
    load_config(args.file, args.overrides)
    print(f"ok: {args.file}")
    return 0


def _config_show(args: argparse.Namespace) -> int:
    print(dump_yaml(load_config(args.file, args.overrides)), end="")
    return 0


def _config_keys(args: argparse.Namespace) -> int:
    print(config_keys_markdown(), end="")
    return 0


def _sim(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import sim_node

    return sim_node.main(cfg)


def _controller(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import controller_node

    return controller_node.main(
        cfg, args.config, tuple(args.overrides), args.watch, args.standby, args.delay_steps
    )


def _delay_steps(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        steps = int(text)
    except ValueError:
        steps = -1
    if steps < 0:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer >= 0, got {text!r}")
    return steps


def _router(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import router

    return router.main(cfg)


def _run(args: argparse.Namespace) -> int:
    if args.config is None:  # the main job: make demo's, with no flags
        args.config = RUN_CONFIG
        args.mode = args.mode or "lockstep"
    cfg = _config(args)
    from antisway import runner

    return runner.main(
        cfg,
        args.config,
        tuple(args.overrides),
        args.scenario or RUN_SCENARIO,
        args.out,
        args.mode,
        args.view,
        args.plots,
    )


def _view(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import view

    return view.main(cfg, args.host, args.port, args.tune)


def _echo(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import tools

    return tools.echo(cfg, args.topics)


def _target(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import tools

    return tools.target(cfg, [args.x, args.y, args.z], args.wait_s)


def _record(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from antisway import tools

    return tools.record(cfg, args.file)


def _report(args: argparse.Namespace) -> int:
    from antisway import report

    return report.main(args.file, args.out)


def _parser() -> argparse.ArgumentParser:
    overrides = argparse.ArgumentParser(add_help=False)
    overrides.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a config key, the value read as YAML, e.g. "
        "--set controller.limits.force_max=[30,30,60] (repeatable)",
    )
    configured = argparse.ArgumentParser(add_help=False, parents=[overrides])
    configured.add_argument(
        "--config", type=Path, metavar="FILE", help="YAML config (default: built-in defaults)"
    )

    parser = argparse.ArgumentParser(
        prog="antisway", description="Model-predictive anti-sway control over Eclipse Zenoh."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, handler: Callable, text: str, *parents) -> argparse.ArgumentParser:
        sub = commands.add_parser(name, help=text, description=text, parents=list(parents))
        sub.set_defaults(handler=handler)
        return sub

    config = commands.add_parser("config", help="check, show and list the configuration")
    config_commands = config.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    check = config_commands.add_parser(
        "check", parents=[overrides], help="validate FILE: prints 'ok: FILE' or the errors"
    )
    check.add_argument("file", type=Path, metavar="FILE")
    check.set_defaults(handler=_config_check)
    show = config_commands.add_parser(
        "show", parents=[overrides], help="print the effective config, every default filled in"
    )
    show.add_argument("file", type=Path, nargs="?", metavar="FILE")
    show.set_defaults(handler=_config_show)
    keys = config_commands.add_parser("keys", help="print every config key as a markdown table")
    keys.set_defaults(handler=_config_keys)

    command("sim", _sim, "run the simulator node", configured)
    controller = command("controller", _controller, "run the controller node", configured)
    controller.add_argument("--watch", action="store_true", help="reload the config file on change")
    controller.add_argument(
        "--standby",
        action="store_true",
        help="if the rig has a controller, wait as a hot standby and take over when it goes",
    )
    controller.add_argument(
        "--delay-steps",
        type=_delay_steps,
        default=0,
        metavar="N|auto",
        help="compensate a command delay of N control periods (predict the state forward); "
        "auto: the delay the sim reports in its status (sim.link.delay_s)",
    )
    command("router", _router, "run a Zenoh router for a site's rigs (bus.listen)", configured)
    run = command(
        "run",
        _run,
        "run sim and controller together through a scenario; with no flags, make demo's "
        "single move on config/default.yaml in lockstep",
        configured,
    )
    run.add_argument(
        "--scenario",
        type=Path,
        metavar="FILE",
        help="scenario YAML (default: config/scenarios/single_move.yaml)",
    )
    run.add_argument(
        "--view",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="also serve the run live to Foxglove (antisway view) on 127.0.0.1:PORT (default 8765)",
    )
    run.add_argument("--out", type=Path, metavar="DIR", help="directory for the recording")
    run.add_argument(
        "--no-plots",
        dest="plots",
        action="store_false",
        help="write metrics.json but no plots (a second less per run: sweeps, CI)",
    )
    pacing = run.add_mutually_exclusive_group()
    for mode, text in (("lockstep", "as fast as the nodes go"), ("realtime", "wall-clock paced")):
        pacing.add_argument(
            f"--{mode}",
            dest="mode",
            action="store_const",
            const=mode,
            help=f"{text} (default: sim.mode; lockstep without --config)",
        )
    view = command(
        "view", _view, "serve the rig live to Foxglove (--tune: its controller tunable)", configured
    )
    view.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    view.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)"
    )
    view.add_argument(
        "--tune",
        action="store_true",
        help="take the panel's parameter sets (reloads): logs in as bus.credentials.operator "
        "instead of bus.credentials.viewer (read-only)",
    )
    echo = command("echo", _echo, "print the rig's messages (all topics by default)", configured)
    echo.add_argument("topics", nargs="*", metavar="TOPIC")
    target = command("target", _target, "send the controller a position target, m", configured)
    for axis in "xyz":
        target.add_argument(axis, type=float, metavar=axis.upper())
    target.add_argument(
        "--wait-s",
        type=float,
        default=5.0,
        metavar="S",
        help="how long to wait for the controller's subscriber, s (default 5)",
    )
    record = command("record", _record, "record every rig message to FILE", configured)
    record.add_argument("file", type=Path, metavar="FILE")
    report = command("report", _report, "plots and a summary of a recording")
    report.add_argument("file", type=Path, metavar="FILE")
    report.add_argument("--out", type=Path, metavar="DIR", help="directory for the report")
    return parser


if __name__ == "__main__":
    sys.exit(main())
