"""Intruders against a secure run, for tests: one separate process, several Zenoh sessions.

    python tests/secure_intruder.py --router tls/ADDRESS:P --certs DIR --rogue DIR
        --run RUN --robots r1,r2,... --steps N --port P   (the run key on standard input)
        [--rounds K] [--daemon tls/ADDRESS:P --host NAME]

Outsiders try to connect to the router: a TLS client that trusts the fleet's CA but shows no
certificate, one with a certificate of another CA (CN `r1`), and a plain TCP client. Each one
that gets a session (none should) subscribes to `fleet/**` and sends a stop.

An insider holds r1's certificate and the run key (a compromised robot): one session (the
forger) sends r2's state and command and a stop on `control`, all made with the run key (a
step out of the run, so a receiver that got one would count it as rejected), a request to the
nemesis as if from the world (to kill r2; the orchestrator would list it as refused), and
declares r2's liveliness token; another (the spy) subscribes to `fleet/**`, to r2's sensing and to the world's
frames. It prints `first round sent` once the forgeries have gone out, goes on every 20 ms
until SIGTERM (or for K rounds), then prints one JSON line: the outsiders' outcome, what the
spy received, what was put per key. Without a run key on standard input (an empty line) the
forgeries are made with a key of its own: a receiver that got one would count it rejected.

With `--daemon`, r1's certificate also asks a secure `fleet host` daemon's own router to tear
the run down and to say hello (only an orchestrator's certificate may): the replies it got
are reported (`daemon_replies`, none expected)."""

from __future__ import annotations

import argparse
import json
import secrets
import signal
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from protocol.wire import keys  # noqa: E402
from protocol.wire.messages import Command, Control, NemesisOp, State, encode  # noqa: E402
from protocol.session.tls_files import Tls  # noqa: E402
from protocol.session.transport import secure_client_config  # noqa: E402


def outsider_config(endpoint: str, tls: dict | None) -> zenoh.Config:
    link: dict = {"protocols": [endpoint.split("/", 1)[0]]}
    if tls is not None:
        link["tls"] = tls
    return zenoh.Config.from_json5(json.dumps({
        "mode": "client", "listen": {"endpoints": []},
        "connect": {"endpoints": [endpoint], "timeout_ms": 2000},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": link}}))


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--router", required=True)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--certs", type=Path, required=True)
    parser.add_argument("--rogue", type=Path, required=True)
    parser.add_argument("--run", required=True)
    parser.add_argument("--robots", required=True)
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--rounds", type=int, default=None)
    parser.add_argument("--daemon", default=None)
    parser.add_argument("--host", default=None)
    args = parser.parse_args()
    run_key = bytes.fromhex(sys.stdin.readline().strip()) or secrets.token_bytes(32)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    ca = str(args.certs / "fleet-ca.pem")
    outsiders = {
        "no_certificate": outsider_config(args.router, {"root_ca_certificate": ca}),
        "other_ca": outsider_config(args.router, {
            "root_ca_certificate": ca, "enable_mtls": True,
            "connect_certificate": str(args.rogue / "r1.pem"),
            "connect_private_key": str(args.rogue / "r1.key")}),
        "plain_tcp": outsider_config("tcp/" + args.router.split("/", 1)[1], None),
    }
    outcome: dict[str, str] = {}
    received: Counter[str] = Counter()
    sessions = []
    for name, config in outsiders.items():
        try:
            session = zenoh.open(config)
        except Exception as err:        # refused: what the fleet wants
            outcome[name] = f"refused: {' '.join(str(err).split())[:200]}"
            continue
        outcome[name] = "connected"
        session.declare_subscriber("fleet/**", lambda s, n=name: received.update([n]))
        session.put(keys.control(args.run), b"stop")
        sessions.append(session)

    r1 = Tls.of(args.certs, "r1")
    forger = zenoh.open(secure_client_config([args.router], r1))
    spy = zenoh.open(secure_client_config([args.router], r1))
    for key in ("fleet/**", keys.sense(args.run, "r2"), keys.frame(args.run)):
        spy.declare_subscriber(key, lambda s, k=key: received.update([f"spy {k}"]))
    forger.liveliness().declare_token(keys.alive(args.run, "r2"))
    sent: Counter[str] = Counter()
    now = time.time()
    forgeries = [(where, encode(msg, run_key, where)) for where, msg in [
        (keys.state(args.run, "r2"), State("r2", 1, now, 10 ** 9, 1, (50.0, 50.0), (5.0, 5.0),
                                           0.0)),
        (keys.command(args.run, "r2"), Command(
            "r2", 1, now, 10 ** 9, 1, 0.0, 3.0, (0.0, 0.0), 0.0, 0.0, (0.0, 0.0), [], [])),
        (keys.control(args.run), Control(keys.ORCHESTRATOR, 99, now, "stop", -1)),
        (keys.nemesis(args.run), NemesisOp(keys.WORLD, 1, now, 3, 0, "kill", "r2")),
    ]]
    time.sleep(0.3)                     # the declarations are in place

    def send_round() -> None:
        for key, payload in forgeries:
            forger.put(key, payload)
            sent[key] += 1
    daemon_replies: list[str] = []
    if args.daemon:
        import msgpack
        asker = zenoh.open(secure_client_config([args.daemon], r1))
        sessions.append(asker)
        for op in ("teardown", "hello"):
            request = msgpack.packb({"version": 1, "op": op, "run": args.run})
            for reply in asker.get(keys.host_rpc(args.host), payload=request, timeout=2.0):
                daemon_replies.append(op)
    send_round()
    print("first round sent", flush=True)
    rounds = 1
    while not stopping and (args.rounds is None or rounds < args.rounds):
        time.sleep(0.02)
        send_round()
        rounds += 1
    time.sleep(0.2)
    for session in (forger, spy, *sessions):
        session.close()
    print(json.dumps({"outsiders": outcome, "received": dict(received), "sent": dict(sent),
                      "daemon_replies": daemon_replies}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
