"""`python -m agent` (or `fleet agent`): one robot process, normally started by `fleet run`."""

from __future__ import annotations

import argparse
import sys

from protocol.shell import add_process_args


def build_parser(prog: str = "fleet agent") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="One robot's controller: subscribes "
                                     "to its sensing and its neighbours' states over Zenoh and "
                                     "publishes its state and command.")
    parser.add_argument("--id", required=True, help="this robot's id in the scenario")
    parser.add_argument("--join", action="store_true",
                        help="join a running fleet (a restart): do not wait for the start")
    parser.add_argument("--rejoin-connect", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to connect to as well when (re)joining a running fleet "
                             "(repeatable)")
    add_process_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from protocol.shell import leave_when_orphaned
    leave_when_orphaned()
    from agent.process import main_agent
    from protocol.scenario.errors import ScenarioError
    from protocol.shell import run_process
    from protocol.session.tls_files import TlsFilesError
    from protocol.session.transport import Transport, session_config, tls_from_args

    def validate(s) -> None:
        if args.id not in s.robot_ids:
            raise ScenarioError("", f"robot {args.id!r} is not in the scenario", str(args.scenario))

    try:
        tls = tls_from_args(args)
    except TlsFilesError as err:
        print(f"{args.id}: error: {err}", file=sys.stderr)
        return 2

    def rejoin_config():
        return session_config(args.listen, args.connect + args.rejoin_connect,
                              user_config=args.zenoh_config, tls=tls)

    return run_process(args.id, args, lambda s, transport: main_agent(
        s, args.id, args.run, transport, args.realtime, args.start_timeout, args.join,
        reopen=lambda: Transport(rejoin_config(), transport.key, transport.clock_offset_s,
                                 exact_keys=tls is not None, direct=transport.direct)),
        validate, config=rejoin_config() if args.join else None, direct=True)


if __name__ == "__main__":
    sys.exit(main())
