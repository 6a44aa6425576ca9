"""Who may say and hear what in a secure run: Zenoh access-control rules made from the scenario.

Default deny. Every subject is a certificate's common name (the mTLS identity of a process),
and every rule names exact keys of this run, no wildcard: Zenoh denies a declaration wider than
what a rule allows as a whole, and a robot's rules must not cover another robot's keys.

A router applies the rules on its own links only, with the remote side of each link as the
subject: `ingress` is what that process sends the router, `egress` what the router forwards to
it. Because every fleet process is a client of a router and listens nowhere, each message enters
the routers' mesh through the router of its sender, which checks it against the sender's
identity; routers trust each other (a `host-<name>` subject may route anything of the fleet).

Per identity, the messages it may send (`put`, `liveliness_token`, queries and replies) are
its own keys; what it may receive is what it subscribes to. A declared publisher only learns
of matching subscribers when the router may tell it about them (`declare_subscriber` egress on
the publisher's own keys): without that it drops everything silently.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from protocol.wire import keys
from protocol.scenario.spec import Scenario


@dataclass
class Grants:
    """What one identity may do, by message kind (exact keys)."""

    put: list[str] = field(default_factory=list)
    """Keys it publishes."""
    subscribe: list[str] = field(default_factory=list)
    """Keys it subscribes to (and receives)."""
    tokens: list[str] = field(default_factory=list)
    """Liveliness tokens it declares."""
    watch: list[str] = field(default_factory=list)
    """Liveliness tokens it watches."""
    serve: list[str] = field(default_factory=list)
    """Queryables it declares (it receives those queries, sends their replies)."""
    ask: list[str] = field(default_factory=list)
    """Keys it queries (it receives their replies)."""


def rejoin_tokens(s: Scenario, run: str, robot: str) -> list[str]:
    """The `rejoined` tokens a robot may declare: one per thaw the scenario plans for it (an
    exact key each, as a router with exact-key rules needs)."""
    thaws = sum(1 for e in s.process_events if e.robot == robot and e.action == "thaw")
    return [keys.rejoined(run, robot, n) for n in range(1, thaws + 1)]


def grants(s: Scenario, run: str, hosts: list[str]) -> dict[str, Grants]:
    """Identity -> what it may do in this run (hosts: the routers' names). The dashboard's
    grants are there whether or not a run has one (its frames go nowhere without it)."""
    ids = list(s.robot_ids)
    processes = [keys.WORLD, *ids, keys.DASHBOARD]
    out: dict[str, Grants] = {}
    for rid in ids:
        neighbours = [nid for nid, _ in s.neighbours(rid)]
        out[rid] = Grants(
            put=[keys.state(run, rid), keys.command(run, rid), keys.stats(run, rid)],
            subscribe=[keys.sense(run, rid), *(keys.state(run, n) for n in neighbours),
                       keys.world_round(run), keys.control(run)],
            tokens=[keys.alive(run, rid), keys.ready(run, rid), *rejoin_tokens(s, run, rid)],
            watch=[keys.alive(run, w) for w in (keys.WORLD, keys.ORCHESTRATOR, *neighbours)],
            ask=[keys.params(run, rid)])
    out[keys.WORLD] = Grants(
        put=[*(keys.sense(run, r) for r in ids), keys.world_round(run), keys.progress(run),
             keys.nemesis(run), keys.stats(run, keys.WORLD), keys.frame(run)],
        subscribe=[*(keys.command(run, r) for r in ids), keys.control(run)],
        tokens=[keys.alive(run, keys.WORLD), keys.ready(run, keys.WORLD)],
        watch=[*(keys.alive(run, p) for p in (keys.ORCHESTRATOR, *processes) if p != keys.WORLD),
               *(keys.ready(run, r) for r in ids),
               *(key for r in ids for key in rejoin_tokens(s, run, r))],
        ask=[keys.params(run, keys.WORLD)])
    out[keys.DASHBOARD] = Grants(
        put=[keys.stats(run, keys.DASHBOARD)],
        subscribe=[keys.frame(run), keys.control(run)],
        tokens=[keys.alive(run, keys.DASHBOARD), keys.ready(run, keys.DASHBOARD)],
        watch=[keys.alive(run, keys.WORLD), keys.alive(run, keys.ORCHESTRATOR)],
        ask=[keys.params(run, keys.DASHBOARD)])
    out[keys.ORCHESTRATOR] = Grants(
        put=[keys.control(run)],
        subscribe=[keys.progress(run), keys.nemesis(run),
                   *(keys.stats(run, p) for p in processes)],
        tokens=[keys.alive(run, keys.ORCHESTRATOR)],
        watch=[*(keys.alive(run, p) for p in processes), *(keys.ready(run, p) for p in processes),
               *(keys.host(h) for h in hosts)],
        serve=[keys.params(run, p) for p in processes],
        ask=[keys.host_rpc(h) for h in hosts])
    return out


def access_control(s: Scenario, run: str, hosts: list[str],
                   router_identities: list[str]) -> dict[str, Any]:
    """The `access_control` section of a router's Zenoh config for this run."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def rule(rid: str, messages: list[str], flow: str, key_exprs: list[str]) -> str | None:
        if not key_exprs:
            return None
        rules.append({"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
                      "key_exprs": sorted(set(key_exprs))})
        return rid

    for who, g in grants(s, run, hosts).items():
        made = [
            rule(f"{who}-put", ["put", "delete"], "ingress", g.put),
            # its publishers learn of the subscribers to its own keys
            rule(f"{who}-put-match", ["declare_subscriber"], "egress", g.put),
            rule(f"{who}-sub", ["declare_subscriber"], "ingress", g.subscribe),
            rule(f"{who}-recv", ["put", "delete"], "egress", g.subscribe),
            rule(f"{who}-token", ["liveliness_token"], "ingress", g.tokens),
            rule(f"{who}-watch", ["declare_liveliness_subscriber", "liveliness_query"],
                 "ingress", g.watch),
            rule(f"{who}-watch-recv", ["liveliness_token"], "egress", g.watch),
            rule(f"{who}-serve", ["declare_queryable", "reply"], "ingress", g.serve),
            rule(f"{who}-serve-recv", ["query"], "egress", g.serve),
            rule(f"{who}-ask", ["query"], "ingress", g.ask),
            rule(f"{who}-ask-recv", ["reply", "declare_queryable"], "egress", g.ask),
        ]
        subjects.append({"id": who, "cert_common_names": [who]})
        policies.append({"id": f"{who}-policy", "rules": [r for r in made if r],
                         "subjects": [who]})
    if router_identities:
        everything = ["put", "delete", "declare_subscriber", "query", "declare_queryable",
                      "reply", "liveliness_token", "declare_liveliness_subscriber",
                      "liveliness_query"]
        made = [rule(f"routers-{flow}", everything, flow, ["fleet/**"])
                for flow in ("ingress", "egress")]
        subjects.append({"id": "routers", "cert_common_names": sorted(router_identities)})
        policies.append({"id": "routers-policy", "rules": [r for r in made if r],
                         "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def daemon_access_control(router_identities: list[str]) -> dict[str, Any]:
    """The `access_control` section of a `fleet host` daemon's own router (its control plane,
    the same for every run): an orchestrator may ask any host's requests and watch the hosts'
    tokens, and declare the token by which the daemons know it is there (`fleet/<run>/alive/
    orchestrator`); daemons that dial each other route everything of the fleet. A robot, the
    world or anyone else the CA certified may do nothing here: their run has its own routers."""
    everything = ["put", "delete", "declare_subscriber", "query", "declare_queryable",
                  "reply", "liveliness_token", "declare_liveliness_subscriber",
                  "liveliness_query"]
    rpc, tokens = keys.all_hosts() + "/rpc", keys.all_hosts()
    orchestrator_alive = "fleet/*/alive/" + keys.ORCHESTRATOR
    rules = [
        {"id": "orchestrator-ask", "messages": ["query"], "flows": ["ingress"], "key_exprs": [rpc]},
        {"id": "orchestrator-ask-recv", "messages": ["reply", "declare_queryable"],
         "flows": ["egress"], "key_exprs": [rpc]},
        {"id": "orchestrator-watch", "messages": ["declare_liveliness_subscriber",
                                                  "liveliness_query"],
         "flows": ["ingress"], "key_exprs": [tokens]},
        {"id": "orchestrator-watch-recv", "messages": ["liveliness_token"], "flows": ["egress"],
         "key_exprs": [tokens]},
        {"id": "orchestrator-token", "messages": ["liveliness_token"], "flows": ["ingress"],
         "key_exprs": [orchestrator_alive]},
    ]
    policies = [{"id": "orchestrator-policy", "rules": [r["id"] for r in rules],
                 "subjects": [keys.ORCHESTRATOR]}]
    subjects = [{"id": keys.ORCHESTRATOR, "cert_common_names": [keys.ORCHESTRATOR]}]
    if router_identities:
        rules += [{"id": f"daemons-{flow}", "messages": everything, "flows": [flow],
                   "key_exprs": ["fleet/**"]} for flow in ("ingress", "egress")]
        subjects.append({"id": "daemons", "cert_common_names": sorted(router_identities)})
        policies.append({"id": "daemons-policy", "rules": ["daemons-ingress", "daemons-egress"],
                         "subjects": ["daemons"]})
    for r in rules:
        r["permission"] = "allow"
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
