"""Credentials for one vehicle + ground pair: a CA, one certificate per identity, the Zenoh configs
that use them (TLS with client certificates, access control on the router) and a MAVLink 2
signing key. See docs/SECURITY.md for what each piece stops.

Layout written under `out` (directories 0700, files 0600)::

    ca/       ca.pem, ca.key            the CA: only needed to issue more; keep it offline
    vehicle/  ca.pem, {stage}.pem/.key, {stage}.json5 for camera .. gateway, mavlink.key,
              router.pem/.key, router.json5 (the shipped `edge` profile runs the router on board),
              host-{a}-{b}.pem/.key/.json5 for each stage host (`hosts:` in a profile, below)
    ground/   ca.pem, ground.pem/.key, ground.json5, and the router's files again, for a router
              on the laptop instead (deploy/README.md)

Each identity's certificate carries its role in the common name (`nsl-{v}-{stage}`, `nsl-ground`,
`nsl-router`); the router's access-control list grants rights by that name, so a key expression is
writable only by the one identity that owns it (the proposal key by the ranker's certificate alone).

A stage host (`nsl stage host pssg,reasoner,ranker`, nsl_runtime.stagehost) runs several stages on
one Zenoh session, and a session presents one certificate: the router's access control matches
its subject by that certificate's common name, so a host cannot borrow each stage's identity. It
gets its own, `nsl-{v}-host-pssg-reasoner-ranker`, whose policy is exactly the union of its
stages' rules (the same rule ids): it may publish, serve and declare liveliness tokens where one
of its stages may, and nowhere else. `provision` issues one for every run of adjacent in-process
stages (`default_hosts()`: the layouts a linear dataflow groups) and for each `hosts` group asked
for; `add_hosts` issues more later from the CA and rewrites the routers' access control.
Certificates are made with the `openssl` command-line tool (EC P-256, SHA-256).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from nsl_schemas import Keys
from nsl_schemas.dataflow import pipeline

from .replica import REPLICABLE

__all__ = ["VEHICLE_IDENTITIES", "HOSTABLE", "GROUND", "ROUTER", "Provisioned", "ProvisionError", "common_name",
           "access_control", "router_config", "client_config", "provision", "add_hosts", "host_identity",
           "host_stages", "default_hosts", "default_secrets_dir", "SECRETS_ENV"]

VEHICLE_IDENTITIES = pipeline().stage_names  # every stage of the pipeline definition runs on the vehicle
# What `nsl stage host` can hold: the stage cores the in-process pipeline composes.
HOSTABLE = pipeline().inprocess
HOST_PREFIX = "host-"
GROUND = "ground"
ROUTER = "router"
SECRETS_ENV = "NSL_SECRETS"
DEFAULT_PORT = 7447

# Every message kind Zenoh's access control knows (zenoh 1.x AclMessage).
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
_READ = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]
_SERVE = ["put", "delete", "declare_queryable", "reply"]


class ProvisionError(RuntimeError):
    """Provisioning could not finish (openssl missing or failing, output directory not empty)."""


def default_secrets_dir() -> Path:
    """`$NSL_SECRETS`, else `~/.config/nsl/secrets`: where `nsl secure provision` writes by default
    and where the edge / ground profiles look."""
    env = os.environ.get(SECRETS_ENV)
    return Path(env).expanduser() if env else Path.home() / ".config" / "nsl" / "secrets"


def host_identity(stages: Sequence[str]) -> str:
    """The identity a stage host runs with: `host-pssg-reasoner-ranker` (members in dataflow order,
    whatever order they were given in); a group of one is that stage's own identity.
    Raises ValueError for a stage a host cannot hold, or one named twice."""
    names = list(stages)
    bad = [n for n in names if n not in HOSTABLE]
    if not names or bad:
        raise ValueError(f"{bad[0] if bad else 'an empty group'!r} cannot run in a stage host; "
                         f"it holds {', '.join(HOSTABLE)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a stage is named twice in the host {'+'.join(names)}")
    ordered = sorted(names, key=VEHICLE_IDENTITIES.index)
    return ordered[0] if len(ordered) == 1 else HOST_PREFIX + "-".join(ordered)


def host_stages(identity: str) -> tuple[str, ...] | None:
    """The stages of a host identity (`host-pssg-reasoner` -> (pssg, reasoner)); None for any other name."""
    if not identity.startswith(HOST_PREFIX):
        return None
    names = tuple(identity[len(HOST_PREFIX):].split("-"))
    try:
        return names if len(names) > 1 and host_identity(names) == identity else None
    except ValueError:
        return None


def default_hosts() -> list[tuple[str, ...]]:
    """Every run of two or more adjacent in-process stages in dataflow order (segmenter+pssg ..
    segmenter+pssg+reasoner+ranker): the groups in which a host saves a hop; six today."""
    order = [n for n in VEHICLE_IDENTITIES if n in HOSTABLE]
    return [tuple(order[i:j]) for i in range(len(order)) for j in range(i + 2, len(order) + 1)]


def common_name(vehicle: str, identity: str) -> str:
    """The certificate common name of an identity: `nsl-{v}-{stage}`, `nsl-{v}-host-{a}-{b}`,
    `nsl-ground`, `nsl-router`."""
    if identity in (GROUND, ROUTER):
        return f"nsl-{identity}"
    if identity not in VEHICLE_IDENTITIES and host_stages(identity) is None:
        raise ValueError(f"unknown identity {identity!r}; known: {', '.join((*VEHICLE_IDENTITIES, GROUND, ROUTER))}"
                         f" and host-A-B for stages a host holds ({', '.join(HOSTABLE)})")
    return f"nsl-{Keys(vehicle).vehicle}-{identity}"


def command_keys(vehicle: str) -> list[str]:
    """Key expressions only the ground may write or query: the mission and rule sets."""
    keys = Keys(vehicle)
    return [f"{keys.mission}/**", f"{keys.rules}/**"]


def access_control(vehicle: str, hosts: Sequence[str] = ()) -> dict:
    """The router's Zenoh `access_control` section for one vehicle and its ground station.

    Default deny. Every identity of the pair may subscribe and query anything under `nsl/**` but is
    sent only `nsl/{v}/**`; vehicle stage S may publish, serve queries and reply only under
    `nsl/{v}/S/**` (the gateway also `nsl/{v}/vehicle/**`, the ranker also serves the mission
    query, the reasoner the rules query) and declare only its own liveliness token (the segmenter
    also its replicas' `nsl/{v}/alive/segmenter/{id}`, nsl_runtime.replica); the ground alone may
    put or query the command keys (`nsl/{v}/mission/**`, `nsl/{v}/rules/**`), which are denied to
    every vehicle identity. `hosts`: host identities (`host_identity`), each given the union of its
    stages' rules, nothing more. A certificate with any other common name, or none, gets nothing.
    """
    keys = Keys(vehicle)
    root, v = keys.root, keys.vehicle
    rules: list[dict] = [
        {"id": f"{v}_receive", "permission": "allow", "flows": ["egress"], "messages": _ALL_MESSAGES,
         "key_exprs": [f"{root}/**"]},
        {"id": f"{v}_read", "permission": "allow", "flows": ["ingress"], "messages": _READ, "key_exprs": ["nsl/**"]},
        {"id": f"{v}_no_commands", "permission": "deny", "flows": ["ingress"], "messages": ["put", "delete", "query"],
         "key_exprs": command_keys(vehicle)},
        {"id": f"{v}_ground_commands", "permission": "allow", "flows": ["ingress"],
         "messages": ["put", "delete", "query"], "key_exprs": command_keys(vehicle)},
        {"id": f"{v}_ground_own", "permission": "allow", "flows": ["ingress"], "messages": _SERVE + ["liveliness_token"],
         "key_exprs": [f"{root}/ground/**"]},
    ]
    subjects = [{"id": f"{v}_ground", "cert_common_names": [common_name(vehicle, GROUND)]}]
    policies = [{"id": f"{v}_ground", "subjects": [f"{v}_ground"],
                 "rules": [f"{v}_receive", f"{v}_read", f"{v}_ground_commands", f"{v}_ground_own"]}]
    vehicle_rules = [f"{v}_receive", f"{v}_read", f"{v}_no_commands"]
    mine: dict[str, list[str]] = {}  # stage -> the ids of the rules only it (and hosts holding it) has
    for stage in VEHICLE_IDENTITIES:
        own = [f"{root}/{stage}/**"] + ([f"{root}/vehicle/**"] if stage == "gateway" else [])
        serve = {"id": f"{v}_{stage}_serve", "permission": "allow", "flows": ["ingress"], "messages": _SERVE,
                 "key_exprs": own}
        # A replica's own token sits under the stage's (`nsl/{v}/alive/segmenter/{id}`).
        tokens = [keys.alive(stage)] + ([f"{keys.alive(stage)}/*"] if stage in REPLICABLE else [])
        alive = {"id": f"{v}_{stage}_alive", "permission": "allow", "flows": ["ingress"],
                 "messages": ["liveliness_token"], "key_exprs": tokens}
        rules += [serve, alive]
        mine[stage] = [serve["id"], alive["id"]]
        if stage == "ranker":  # the ranker answers `nsl/{v}/mission` queries with the mission it runs
            rules.append({"id": f"{v}_ranker_mission", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": [keys.mission]})
            mine[stage].append(f"{v}_ranker_mission")
        if stage == "reasoner":  # the reasoner answers `nsl/{v}/rules` queries (rule hot swap, `nsl rules deploy`)
            rules.append({"id": f"{v}_reasoner_rules", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": [keys.rules]})
            mine[stage].append(f"{v}_reasoner_rules")
        subjects.append({"id": f"{v}_{stage}", "cert_common_names": [common_name(vehicle, stage)]})
        policies.append({"id": f"{v}_{stage}", "subjects": [f"{v}_{stage}"], "rules": [*vehicle_rules, *mine[stage]]})
    for ident in dict.fromkeys(hosts):
        members = host_stages(ident)
        if members is None:
            raise ValueError(f"{ident!r} is not a host identity (host_identity(stages))")
        sid = f"{v}_{ident.replace('-', '_')}"
        subjects.append({"id": sid, "cert_common_names": [common_name(vehicle, ident)]})
        policies.append({"id": sid, "subjects": [sid], "rules": [*vehicle_rules, *(r for m in members for r in mine[m])]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _tls(**paths: str) -> dict:
    return {"link": {"protocols": ["tls"], "tls": {**paths, "enable_mtls": True, "verify_name_on_connect": True,
                                                  "close_link_on_expiration": True}}}


def router_config(vehicle: str, listen: Sequence[str], hosts: Sequence[str] = ()) -> dict:
    """The router's Zenoh config: TLS only, client certificates required, `access_control(vehicle, hosts)`.
    Certificate paths are relative to the file (`zenoh_config` resolves them)."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _tls(root_ca_certificate="ca.pem", listen_certificate="router.pem",
                          listen_private_key="router.key"),
        "access_control": access_control(vehicle, hosts),
    }


def client_config(identity: str, connect: Sequence[str]) -> dict:
    """A stage's (or the ground's) Zenoh config: a TLS client of the router with its own certificate."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _tls(root_ca_certificate="ca.pem", connect_certificate=f"{identity}.pem",
                          connect_private_key=f"{identity}.key"),
    }


@dataclass
class Provisioned:
    """What `provision` wrote: directory -> [(file, what it is)]."""

    root: Path
    files: dict[str, list[tuple[str, str]]] = field(default_factory=dict)

    def describe(self) -> str:
        lines = [f"credentials in {self.root} (directories 0700, files 0600):"]
        width = max([16, *(len(name) for items in self.files.values() for name, _ in items)])
        for sub, items in self.files.items():
            lines.append(f"  {self.root / sub}/")
            lines += [f"    {name:<{width}} {what}" for name, what in items]
        return "\n".join(lines)


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise ProvisionError("the openssl command is needed to make certificates and is not on PATH")
    proc = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise ProvisionError(f"openssl {args[0]} failed: {last}")


def _san(hosts: Sequence[str]) -> str:
    import ipaddress

    out = []
    for h in hosts:
        try:
            ipaddress.ip_address(h)
            out.append(f"IP:{h}")
        except ValueError:
            out.append(f"DNS:{h}")
    return ",".join(out)


def _issue(work: Path, name: str, cn: str, san: str, days: int) -> None:
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{name}.key",
             "-out", f"{name}.csr", "-subj", f"/CN={cn}", cwd=work)
    (work / f"{name}.ext").write_text(f"subjectAltName={san}\nbasicConstraints=critical,CA:FALSE\n"
                                      "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-sha256", "-days", str(days), "-out", f"{name}.pem", "-extfile", f"{name}.ext", cwd=work)


def _write(path: Path, data: str | bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
    os.chmod(path, 0o600)


def provision(out: Path, vehicle: str = "uav0", router_hosts: Sequence[str] = ("127.0.0.1",),
              port: int = DEFAULT_PORT, days: int = 825, force: bool = False,
              stage_hosts: Sequence[Sequence[str]] = ()) -> Provisioned:
    """Writes a CA, the vehicle's and the ground's certificates and Zenoh configs and a MAVLink
    signing key under `out` (layout in the module docstring).

    `router_hosts`: the addresses (IP or DNS names) the router is reached at and listens on; they
    go into the router certificate (with 127.0.0.1 and localhost), which clients verify against the
    address they connect to, and the first is the connect address written into the configs and,
    with 127.0.0.1, what the router's config listens on. `port`: the router's TCP
    port. `stage_hosts`: stage groups that run in one host beyond `default_hosts()`, each given a
    host identity. Refuses a non-empty `out` unless `force`. Raises ProvisionError or ValueError
    with one line.
    """
    vehicle = Keys(vehicle).vehicle  # validates the id
    hosts = [h.strip() for h in router_hosts if h.strip()]
    if not hosts:
        raise ValueError("at least one router address is needed")
    if hosts[0] in ("0.0.0.0", "::"):
        raise ValueError("the router address must be the interface it serves, not 0.0.0.0 / ::")
    if not 0 < port < 65536:
        raise ValueError(f"port must be 1..65535, got {port}")
    host_ids = _host_ids([*default_hosts(), *stage_hosts])
    out = Path(out).expanduser()
    if out.exists() and any(out.iterdir()) and not force:
        raise ProvisionError(f"{out} is not empty; pass --force to replace its credentials")
    endpoint = f"tls/{_bracket(hosts[0])}:{port}"
    listen = list(dict.fromkeys([f"tls/127.0.0.1:{port}", endpoint]))  # the on-board stages, the radio link
    old = os.umask(0o077)
    try:
        out.mkdir(parents=True, exist_ok=True)
        os.chmod(out, 0o700)
        with tempfile.TemporaryDirectory(prefix="nsl-provision-") as tmp:
            work = Path(tmp)
            _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                     "-keyout", "ca.key", "-out", "ca.pem", "-sha256", "-days", str(days + 365),
                     "-subj", f"/CN=nsl-ca-{vehicle}", "-addext", "basicConstraints=critical,CA:TRUE",
                     "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=work)
            # Loopback too: the stages beside an on-board router reach it at 127.0.0.1 and verify its name.
            _issue(work, ROUTER, common_name(vehicle, ROUTER), _san(list(dict.fromkeys([*hosts, "127.0.0.1", "localhost"]))),
                   days)
            for ident in (*VEHICLE_IDENTITIES, *host_ids, GROUND):
                cn = common_name(vehicle, ident)
                _issue(work, ident, cn, f"DNS:{cn}", days)
            result = Provisioned(out)
            dirs = {"ca": out / "ca", "vehicle": out / "vehicle", "ground": out / "ground"}
            for d in dirs.values():
                d.mkdir(exist_ok=True)
                os.chmod(d, 0o700)
            ca = (work / "ca.pem").read_bytes()
            _write(dirs["ca"] / "ca.pem", ca)
            _write(dirs["ca"] / "ca.key", (work / "ca.key").read_bytes())
            result.files["ca"] = [("ca.pem", "CA certificate"), ("ca.key", "CA private key: keep offline")]
            for sub, idents in (("vehicle", (*VEHICLE_IDENTITIES, *host_ids, ROUTER)), ("ground", (ROUTER, GROUND))):
                d = dirs[sub]
                _write(d / "ca.pem", ca)
                items = [("ca.pem", "CA certificate (verifies every peer)")]
                for ident in idents:
                    conf = router_config(vehicle, listen, host_ids) if ident == ROUTER else client_config(ident, [endpoint])
                    items += _place(work, d, vehicle, ident, conf)
                result.files[sub] = items
            # A passphrase, not the raw key: the key is its SHA-256, as MAVProxy's `signing setup` and
            # Mission Planner derive it, so the same text works in both.
            _write(dirs["vehicle"] / "mavlink.key", secrets.token_urlsafe(32) + "\n")
            result.files["vehicle"].append(("mavlink.key", "MAVLink 2 signing passphrase (key = its SHA-256): set the same on the autopilot"))
            return result
    finally:
        os.umask(old)


def add_hosts(out: Path, groups: Sequence[Sequence[str]], days: int = 825) -> Provisioned:
    """Issues a host identity for each of `groups` into an existing provisioning under `out`, from
    its CA (`ca/`), and rewrites both routers' configs (`vehicle/router.json5`, `ground/router.json5`)
    with the access control for every host identity `vehicle/` then holds; a running router takes
    the new rules when restarted. Raises ProvisionError (no provisioning there, no CA key) or
    ValueError (a group a host cannot hold) with one line."""
    out = Path(out).expanduser()
    new = _host_ids(groups)
    if not new:
        raise ValueError("name at least one stage host, e.g. pssg,reasoner")
    vdir, ca_dir = out / "vehicle", out / "ca"
    missing = [p for p in (ca_dir / "ca.pem", ca_dir / "ca.key", vdir / "router.json5", vdir / "camera.json5")
               if not p.is_file()]
    if missing:
        raise ProvisionError(f"{out}: no {missing[0].relative_to(out)}; issuing a host needs a whole provisioning "
                             "with its CA key (`nsl secure provision` first, or where ca/ is kept)")
    there = [i for i in new if (vdir / f"{i}.json5").exists()]
    if there:
        raise ProvisionError(f"{vdir / there[0]}.json5 is there already: that host is provisioned; nothing issued")
    vehicle = _ca_vehicle(ca_dir / "ca.pem")
    endpoint = json.loads((vdir / "camera.json5").read_text())["connect"]["endpoints"]
    old = os.umask(0o077)
    try:
        with tempfile.TemporaryDirectory(prefix="nsl-provision-") as tmp:
            work = Path(tmp)
            shutil.copyfile(ca_dir / "ca.pem", work / "ca.pem")
            shutil.copyfile(ca_dir / "ca.key", work / "ca.key")
            result = Provisioned(out, {"vehicle": []})
            for ident in new:
                cn = common_name(vehicle, ident)
                _issue(work, ident, cn, f"DNS:{cn}", days)
                result.files["vehicle"] += _place(work, vdir, vehicle, ident, client_config(ident, endpoint))
            held = sorted(f.stem for f in vdir.glob(f"{HOST_PREFIX}*.json5") if host_stages(f.stem) is not None)
            for sub in ("vehicle", "ground"):
                router = out / sub / "router.json5"
                if router.is_file():
                    conf = json.loads(router.read_text())
                    conf["access_control"] = access_control(vehicle, held)
                    _write(router, json.dumps(conf, indent=2) + "\n")
                    result.files.setdefault(sub, []).append(
                        ("router.json5", f"access control now with {len(held)} host identities: restart the router"))
            return result
    finally:
        os.umask(old)


def _host_ids(groups: Sequence[Sequence[str]]) -> list[str]:
    """Host identities of `groups`, each once (a group of one is the stage itself: no new identity)."""
    ids = [host_identity(g) for g in groups]
    return list(dict.fromkeys(i for i in ids if i.startswith(HOST_PREFIX)))


def _place(work: Path, d: Path, vehicle: str, ident: str, conf: dict) -> list[tuple[str, str]]:
    """Writes one identity's certificate, key and Zenoh config into `d`; what `describe` lists."""
    _write(d / f"{ident}.pem", (work / f"{ident}.pem").read_bytes())
    _write(d / f"{ident}.key", (work / f"{ident}.key").read_bytes())
    _write(d / f"{ident}.json5", json.dumps(conf, indent=2) + "\n")
    if ident == ROUTER:
        what = "TLS router with access control"
    else:
        members = host_stages(ident)
        what = f"TLS client of {', '.join(conf['connect']['endpoints'])}" + (
            f", one process for {'+'.join(members)} (their rights, no more)" if members else "")
    return [(f"{ident}.pem", f"certificate CN={common_name(vehicle, ident)}"), (f"{ident}.key", "its private key"),
            (f"{ident}.json5", f"Zenoh config: {what}")]


def _ca_vehicle(ca: Path) -> str:
    """The vehicle id of a provisioning, from its CA's common name (`nsl-ca-{v}`)."""
    exe = shutil.which("openssl")
    if exe is None:
        raise ProvisionError("the openssl command is needed to make certificates and is not on PATH")
    proc = subprocess.run([exe, "x509", "-in", str(ca), "-noout", "-subject", "-nameopt", "RFC2253"],
                          capture_output=True, text=True)
    subject = proc.stdout.strip()
    if proc.returncode != 0 or "CN=nsl-ca-" not in subject:
        raise ProvisionError(f"{ca}: not a NeuroSymLand CA certificate ({subject or proc.stderr.strip()})")
    return Keys(subject.split("CN=nsl-ca-", 1)[1].split(",", 1)[0]).vehicle


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host
