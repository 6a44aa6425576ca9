"""`fleet certs`: a certificate authority and one key and certificate per fleet process.

Every process of a secure run proves who it is with its own certificate in mutual TLS: the
routers read the certificate's common name (CN) and apply that identity's access rules. The
identities are the robot ids, `world`, `dashboard`, `orchestrator` and `host-<name>` for the
router of each host (`host-local` on one machine). Keys are EC P-256; every file is written
owner-only (0600) and an existing set is never overwritten without `force`.

A host certificate is a router's: it serves TLS to the host's clients and connects to the
other routers, so it carries the host's addresses as subject alternative names (the clients
check the name against the address they dial), always with 127.0.0.1 and localhost.

For a fleet across hosts, the folder also gets one subfolder per machine with only what that
machine needs (`for_machines`): `hosts/<name>/` holds the CA's certificate, every router's
certificate (the routers a host trusts), its own router's key and the certificates and keys of
the processes the run places there; `orchestrator/` the orchestrator's. A host whose machine is
taken then gives away its own processes' identities, not the fleet's: the access rules that tie
every key to its sender hold for every other process.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from protocol.wire import keys
from protocol.session.tls_files import CA_NAME as CA

LOCAL_HOST = "local"
VALID_DAYS = 365


class CertsError(ValueError):
    """Certificates that cannot be made or used; the message names the file or the id."""


def host_identity(name: str) -> str:
    """The CN of a host's router."""
    return f"host-{name}"


def identities(robot_ids: Iterable[str], hosts: Iterable[str]) -> list[str]:
    """Every CN of a fleet: robots, the world, the dashboard, the orchestrator, each router.
    Two that would be the same (a robot called `world` or `host-a`) are refused: an identity
    must name one process."""
    fixed = [keys.WORLD, keys.DASHBOARD, keys.ORCHESTRATOR]
    routers = [host_identity(h) for h in hosts]
    out = [*robot_ids, *fixed, *routers]
    seen: set[str] = set()
    for name in out:
        if name in seen:
            raise CertsError(f"identity {name!r} would name two processes (a robot id may be "
                             f"none of {', '.join(fixed)}, nor host-<name>)")
        seen.add(name)
    return out


def _san_for(addresses: Iterable[str]) -> list:
    from cryptography import x509
    names: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for address in addresses:
        try:
            ip = ipaddress.ip_address(address)
        except ValueError:
            entry: object = x509.DNSName(address)
        else:
            entry = x509.IPAddress(ip)
        if entry not in names:
            names.append(entry)
    return names


def parse_addresses(values: Iterable[str], hosts: list[str]) -> dict[str, list[str]]:
    """`--address` values: `IP` (every host's router) or `HOST=IP` (that host's only)."""
    out: dict[str, list[str]] = {h: [] for h in hosts}
    for value in values:
        host, sep, address = value.rpartition("=")
        targets = [host] if sep else hosts
        if sep and host not in out:
            raise CertsError(f"--address {value}: {host!r} is not among the hosts "
                             f"{', '.join(hosts)}")
        if not address:
            raise CertsError(f"--address {value!r}: no address")
        for target in targets:
            out[target].append(address)
    return out


def _write_private(path: Path, data: bytes) -> None:
    """Created owner-only from the first byte (never readable by others, even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


HOSTS_FOLDER = "hosts"
ORCHESTRATOR_FOLDER = "orchestrator"


def for_machines(placement: Mapping[str, str], hosts: list[str]) -> dict[Path, list[str]]:
    """What each machine's subfolder holds (relative folder -> file names): a host's, the CA's
    certificate, every router's certificate, its own router's key, and the certificate and key
    of each process `placement` (process -> host) puts on it; the orchestrator's, the CA's
    certificate and its own pair. Never the CA's key."""
    routers = [f"{host_identity(h)}.pem" for h in hosts]
    out: dict[Path, list[str]] = {}
    for h in hosts:
        placed = sorted(p for p, on in placement.items() if on == h)
        out[Path(HOSTS_FOLDER) / h] = [f"{CA}.pem", *routers, f"{host_identity(h)}.key",
                                       *(f"{p}.{ext}" for p in placed for ext in ("pem", "key"))]
    out[Path(ORCHESTRATOR_FOLDER)] = [f"{CA}.pem", f"{keys.ORCHESTRATOR}.pem",
                                      f"{keys.ORCHESTRATOR}.key"]
    return out


def make_certs(folder: Path, robot_ids: Iterable[str], hosts: list[str],
               addresses: dict[str, list[str]] | None = None, force: bool = False,
               valid_days: int = VALID_DAYS,
               placement: Mapping[str, str] | None = None) -> list[Path]:
    """A CA and one key + certificate per identity, in `folder`; the files written (in
    `folder` itself, not those copied into the machines' subfolders). With `placement`
    (process -> host, as the run will place them) also a subfolder per machine
    (`for_machines`). With `force` every identity and the CA are new, and no machine's folder
    of before keeps a certificate or key (one of a host no longer named is emptied)."""
    names = identities(robot_ids, hosts)
    addresses = addresses or {}
    unknown = sorted(set(placement or {}) - set(names))
    if unknown:
        raise CertsError(f"placement names {', '.join(unknown)}, which have no identity")
    elsewhere = sorted(set((placement or {}).values()) - set(hosts))
    if elsewhere:
        raise CertsError(f"placement names host(s) {', '.join(elsewhere)}, not among "
                         f"{', '.join(hosts)}")
    machines = for_machines(placement, hosts) if placement is not None else {}
    folder.mkdir(parents=True, exist_ok=True)
    planned = [folder / f"{CA}.pem", folder / f"{CA}.key"] + [
        folder / f"{n}.{ext}" for n in names for ext in ("pem", "key")]
    planned += [folder / sub for sub in machines]
    existing = [p for p in planned if p.exists()]
    if existing and not force:
        raise CertsError(f"{existing[0]} exists ({len(existing)} of the files and folders "
                         f"do); pass --force to replace them")
    now = datetime.datetime.now(datetime.timezone.utc)
    validity = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=valid_days))
    written = _write_identities(folder, names, hosts, addresses, validity)
    # replaced (a new CA): the machines' folders of the set before, of hosts no longer named
    # too, would hold keys of identities nothing runs as any more
    earlier = [p for p in (folder / HOSTS_FOLDER).glob("*") if p.is_dir()] + [
        folder / ORCHESTRATOR_FOLDER] if force else []
    for stale in earlier:
        if stale.relative_to(folder) not in machines and stale.is_dir():
            _fill_private_folder(stale, {})
            if not any(stale.iterdir()):
                stale.rmdir()
    for sub, files in machines.items():
        _fill_private_folder(folder / sub, {f: (folder / f).read_bytes() for f in files})
    return written


def _write_identities(folder: Path, names: list[str], hosts: list[str],
                      addresses: dict[str, list[str]],
                      validity: tuple[datetime.datetime, datetime.datetime]) -> list[Path]:
    """A new CA, then a key and a certificate it signs for each identity (a host's router's
    with the host's addresses), every file owner-only; the files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    start, end = validity

    def pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM,
                                 serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA)])
    ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(False, False, False, False, False, True, True,
                                            False, False), critical=True)
               .sign(ca_key, hashes.SHA256()))
    written = [folder / f"{CA}.pem", folder / f"{CA}.key"]
    _write_private(written[1], pem_key(ca_key))
    _write_private(written[0], ca_cert.public_bytes(serialization.Encoding.PEM))
    router_of = {host_identity(h): h for h in hosts}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        san = _san_for(addresses.get(router_of[name], []) if name in router_of else [])
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(san), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_private(folder / f"{name}.key", pem_key(key))
        _write_private(folder / f"{name}.pem", cert.public_bytes(serialization.Encoding.PEM))
        written += [folder / f"{name}.pem", folder / f"{name}.key"]
    return written


def _fill_private_folder(path: Path, files: dict[str, bytes]) -> None:
    """`path` (owner-only) whose certificates and keys are exactly `files` (other files are
    left): a key left there from an earlier set would still give that machine an identity."""
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, 0o700)
    for stale in path.iterdir():
        if stale.is_file() and stale.suffix in (".pem", ".key") and stale.name not in files:
            stale.unlink()
    for name, data in files.items():
        _write_private(path / name, data)
