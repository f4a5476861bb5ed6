"""Deployment profiles (`profile_files/*.yaml`, linked as deploy/profiles) -> the processes `nsl stack up` starts.

A profile names the vehicle, the Zenoh mode and, per stage, its listen endpoint and extra
arguments. In peer mode without a router every stage connects to every other stage's listen
endpoint (a full mesh on loopback); in client mode every stage connects to the router. Which
names a profile may use, the order they start in and the command that starts each come from the
pipeline definition (`nsl_schemas.dataflow`).

What differs between machines is a profile variable (`vars:`): a name with a default, written
`${name}` in any endpoint or argument. `--set name=VALUE` (`nsl stack up`) sets one, else the
environment variable `NSL_NAME` (upper case), else the default applies; so the shipped files run
unedited, and two machines differ by one address.

Two fields say how processes map to stages (docs/DESIGN.md#deployment). `hosts:` groups stages
that share one process (`nsl stage host`, nsl_runtime.stagehost): a list of groups, or a string
such as `pssg+reasoner+ranker` (groups apart by spaces), so that a variable can choose the layout;
a secured profile runs each host with its host identity (nsl_runtime.provision.host_identity). A
stage's `replicas: N` starts N `nsl stage run STAGE --replica` processes (nsl_runtime.replica)
with ids `{host}-r0 ..`, and `cpus:` pins each process of a stage to cores (one core or list of
cores per replica, e.g. `cpus: [0, 1]`, started under `taskset`).
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from nsl_schemas.dataflow import Dataflow, pipeline

from .replica import NOT_REPLICABLE, REPLICABLE, numbered_replica_id
from .supervisor import ChildSpec

__all__ = ["Profile", "ProfileError", "Variable", "load_profile", "parse_sets", "PROFILE_DIR", "VAR_ENV_PREFIX"]

# Shipped in the package, so an installed runtime never looks for the repository's deploy/ folder.
PROFILE_DIR = Path(__file__).resolve().parent / "profile_files"
# `NSL_` + the variable's name in upper case sets it from the environment (`vehicle_addr`: NSL_VEHICLE_ADDR).
VAR_ENV_PREFIX = "NSL_"
_NAME = re.compile(r"[a-z][a-z0-9_]*\Z")
_REF = re.compile(r"\$\{([^}]*)\}")
_STAGE_FIELDS = ("listen", "args", "replicas", "cpus")
MAX_REPLICAS = 64


class ProfileError(ValueError):
    pass


@dataclass
class StageEntry:
    name: str
    listen: str | None = None
    args: list[str] = field(default_factory=list)
    # `replicas: N`: N processes of `nsl stage run NAME --replica`; None: one plain process.
    replicas: int | None = None
    # The cores of each of the stage's processes (one entry per replica); None: not pinned.
    cpus: list[tuple[int, ...]] | None = None

    @property
    def processes(self) -> int:
        return self.replicas or 1


@dataclass(frozen=True)
class Variable:
    """A profile variable: its value and where the value came from (default, NSL_NAME, --set)."""

    name: str
    value: str
    default: str
    origin: str

    @property
    def env(self) -> str:
        return VAR_ENV_PREFIX + self.name.upper()


@dataclass
class Profile:
    name: str
    vehicle: str
    mode: str
    stages: list[StageEntry]
    router: str | None = None
    # What a `router` stage listens on (every endpoint, duplicates dropped); [] means `router`.
    router_listen: list[str] = field(default_factory=list)
    path: Path | None = None
    # The pipeline definition behind the stage names and commands (None: the shipped one).
    dataflow: Dataflow | None = None
    # Credentials from `nsl secure provision`: a directory, relative ones under default_secrets_dir().
    secrets: str | None = None
    # Added to every port of the profile's endpoints, so two deployments on one host stay apart.
    port_offset: int = 0
    # The profile's variables with the values substituted above, in file order.
    variables: list[Variable] = field(default_factory=list)
    # Groups of stages that run in one process (`nsl stage host A,B`, nsl_runtime.stagehost).
    hosts: list[list[str]] = field(default_factory=list)

    def secrets_dir(self) -> Path | None:
        if self.secrets is None:
            return None
        from .provision import default_secrets_dir

        p = Path(self.secrets).expanduser()
        return p if p.is_absolute() else default_secrets_dir() / p

    def _credential(self, name: str) -> list[str]:
        """`--zenoh-config DIR/NAME.json5` of a secured profile (ProfileError if not provisioned)."""
        d = self.secrets_dir()
        if d is None:
            return []
        f = d / f"{name}.json5"
        if not f.is_file() and d.is_dir() and name.startswith("host-"):
            from .provision import host_stages

            group = ",".join(host_stages(name) or ())
            raise ProfileError(f"profile {self.name}: no credentials {f} for the stage host {group.replace(',', '+')}; "
                               f"run `nsl secure host {group}` to issue them from the CA, then restart the router "
                               "(docs/SECURITY.md)")
        if not f.is_file():
            # A directory without the file: provisioned by an older release (no router files on the vehicle).
            how = ("`nsl secure provision --force` to provision again (then copy every part anew and set the new "
                   "mavlink.key on the autopilot)") if d.is_dir() else "`nsl secure provision` first"
            raise ProfileError(f"profile {self.name}: no credentials {f}; run {how} (docs/SECURITY.md)")
        return ["--zenoh-config", str(f)]

    def _signing(self, args: list[str]) -> list[str]:
        d = self.secrets_dir()
        if d is None or "--signing-key" in args or "--insecure-no-signing" in args:
            return []
        return ["--signing-key", str(d / "mavlink.key")]

    def endpoint(self, ep: str | None) -> str | None:
        """`ep` with its port moved by `port_offset`."""
        if ep is None or not self.port_offset:
            return ep
        head, sep, port = ep.rpartition(":")
        if not sep or not port.isdigit():
            raise ProfileError(f"profile {self.name}: port_offset needs endpoints ending in :PORT, got {ep!r}")
        new = int(port) + self.port_offset
        if not 0 < new < 65536:
            raise ProfileError(f"profile {self.name}: port_offset {self.port_offset} moves {ep} out of range")
        return f"{head}:{new}"

    def router_endpoints(self) -> list[str]:
        """What this profile's `router` stage listens on (port offset applied, duplicates dropped)."""
        eps = [self.endpoint(e) for e in (self.router_listen or ([self.router] if self.router else []))]
        return list(dict.fromkeys(e for e in eps if e))

    def security(self) -> str:
        """One line for `nsl stack up`: how this profile's links are protected."""
        if self.secrets_dir() is not None:
            return f"mutual TLS + access control, credentials in {self.secrets_dir()}"
        return "PLAIN Zenoh on loopback: no encryption, authentication or access control (local use only)"

    def children(self, extra: dict[str, list[str]] | None = None, only: set[str] | None = None) -> list[ChildSpec]:
        """One ChildSpec per process: a stage, each replica of a replicated stage (`segmenter-r0`,
        ...), one per host group (`pssg+reasoner+ranker`); `extra[stage]` appends arguments (e.g. the
        demo's frame budget). Raises ProfileError for what cannot start here (missing credentials,
        cores this machine lacks)."""
        extra = extra or {}
        flow = self.dataflow or pipeline()
        listens = {s.name: self.endpoint(s.listen) for s in self.stages if s.listen}
        router = self.endpoint(self.router)
        hosted = self._hosted(extra, listens)
        specs = []
        for s in sorted(self.stages, key=lambda e: flow.start_order.index(e.name)):
            group = hosted.get(s.name)
            if only is not None and s.name not in only and not (group and set(group[1:]) & only):
                continue  # a group starts when any of its members is asked for
            if group is not None and s.name != group[0]:
                continue  # started with its group
            ready: tuple[int, ...] = ()
            if s.name == "router":
                listen = self.router_endpoints()
                if not listen:
                    raise ProfileError(f"profile {self.name}: a router stage needs 'router_listen' or 'router'")
                argv = flow.argv("router", *[w for ep in listen for w in ("--listen", ep)],
                                 *self._credential("router"), *s.args, *extra.get(s.name, []))
                # The stages after it connect to it: start them once it listens, not into a refusal.
                ready = tuple(sorted({p for ep in listen if (p := _port(ep)) is not None}))
                specs.append(ChildSpec(name=s.name, argv=self._pinned(s, 0, argv), ready_ports=ready))
                continue
            if router is None and self.mode == "client":
                raise ProfileError(f"profile {self.name}: client mode needs a 'router' endpoint")
            identity = s.name
            if group is not None:
                from .provision import host_identity

                identity = host_identity(group[1:])
            args = [*s.args, *extra.get(s.name, [])]
            if s.name == "gateway":
                args += self._signing(args)
            for i in range(s.processes):
                # Peers: replica 0 listens where the stage would; the others connect to every listener.
                net = self._net(s.name, listens, router, listen=i == 0) + self._credential(identity)
                if group is not None:  # one process: `stage host A,B,...` instead of `stage run A`
                    launcher = flow.argv(s.name)[:-len(flow.entry(s.name).run)]
                    argv = [*launcher, "stage", "host", ",".join(group[1:]), "--vehicle", self.vehicle, *net]
                    name = "+".join(group[1:])
                elif s.replicas is not None:
                    argv = flow.argv(s.name, "--vehicle", self.vehicle, *net, *args,
                                     "--replica", "--replica-id", numbered_replica_id(i))
                    name = f"{s.name}-r{i}"
                else:
                    argv = flow.argv(s.name, "--vehicle", self.vehicle, *net, *args)
                    name = s.name
                specs.append(ChildSpec(name=name, argv=self._pinned(s, i, argv)))
        return specs

    def _net(self, name: str, listens: dict[str, str | None], router: str | None, listen: bool) -> list[str]:
        """A stage's Zenoh arguments: the router's client, or a peer of every other listener."""
        if self.mode == "client":
            return ["--mode", "client", "--connect", str(router)]
        net = ["--mode", "peer"]
        own = listens.get(name)
        if own and listen:
            net += ["--listen", own]
        for other, ep in listens.items():
            if ep and (other != name or not listen):
                net += ["--connect", ep]
        return net

    def _pinned(self, s: StageEntry, index: int, argv: list[str]) -> list[str]:
        """`argv` under `taskset -c CORES` when the profile pins the stage's process `index`."""
        if s.cpus is None:
            return argv
        cores = s.cpus[index]
        try:
            usable = os.sched_getaffinity(0)
        except (AttributeError, OSError):  # not Linux: taskset is not there either
            usable = set(range(os.cpu_count() or 1))
        bad = [c for c in cores if c not in usable]
        if bad:
            raise ProfileError(f"profile {self.name}: stages.{s.name}.cpus: core {bad[0]} is not one this machine "
                               f"lets it run on ({', '.join(map(str, sorted(usable)))})")
        if shutil.which("taskset") is None:
            raise ProfileError(f"profile {self.name}: stages.{s.name}.cpus needs the taskset command (util-linux), "
                               "which is not on PATH")
        return ["taskset", "-c", ",".join(map(str, cores)), *argv]

    def _hosted(self, extra: dict[str, list[str]], listens: dict[str, str | None]) -> dict[str, list[str]]:
        """stage -> [the member that starts the group, *the group]; keeps one listen endpoint per
        group in `listens` (one session), under the member that starts it."""
        out: dict[str, list[str]] = {}
        flow = self.dataflow or pipeline()
        for group in self.hosts:
            for n in group:
                entry = next(e for e in self.stages if e.name == n)
                if entry.args or extra.get(n):
                    raise ProfileError(f"profile {self.name}: stage {n} runs in a host and cannot take arguments")
                if entry.replicas is not None or entry.cpus is not None:
                    field_ = "replicas" if entry.replicas is not None else "cpus"
                    raise ProfileError(f"profile {self.name}: stages.{n}.{field_}: stage {n} runs in the host "
                                       f"{'+'.join(group)}, which is one process")
            first = min(group, key=flow.start_order.index)
            ep = next((listens[n] for n in sorted(group, key=flow.start_order.index) if listens.get(n)), None)
            for n in group:
                listens.pop(n, None)
            if ep is not None:  # the group's session listens on the endpoint of the member that starts it
                listens[first] = ep
            ordered = sorted(group, key=flow.stage_names.index)  # as its identity names them: dataflow order
            for n in group:
                out[n] = [first, *ordered]
        return out


def _port(endpoint: str) -> int | None:
    tail = endpoint.split("#", 1)[0].split("?", 1)[0].rsplit(":", 1)[-1]
    return int(tail) if tail.isdigit() else None


def parse_sets(items: list[str] | None) -> dict[str, str]:
    """`["camera=0", "mavlink=/dev/ttyACM0,57600"]` -> {name: value}; ProfileError for an item without `=`."""
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ProfileError(f"--set {item!r}: expected NAME=VALUE (e.g. --set vehicle_addr=10.0.0.5)")
        out[name.strip()] = value
    return out


def _variables(path: Path, declared: object, sets: Mapping[str, str], environ: Mapping[str, str]) -> list[Variable]:
    if declared is None:
        declared = {}
    if not isinstance(declared, dict):
        raise ProfileError(f"{path}: vars must be a mapping of name: default")
    out = []
    for name, default in declared.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise ProfileError(f"{path}: vars: {name!r} is not a variable name (lower case, digits, _)")
        if not isinstance(default, (str, int, float)) or isinstance(default, bool):
            raise ProfileError(f"{path}: vars.{name} must be a string or a number, got {default!r}")
        default = str(default)
        env = VAR_ENV_PREFIX + name.upper()
        if name in sets:
            value, origin = sets[name], "--set"
        elif environ.get(env):
            value, origin = environ[env], env
        else:
            value, origin = default, "default"
        out.append(Variable(name, value, default, origin))
    unknown = sorted(set(sets) - set(declared))
    if unknown:
        known = ", ".join(declared) or "none"
        raise ProfileError(f"--set {unknown[0]}: profile {path.stem} has no such variable; its variables: {known}")
    return out


def _substitute(value: object, where: str, path: Path, values: Mapping[str, str]) -> object:
    """`${name}` in a string (or in each string of a list) -> the variable's value."""
    if isinstance(value, list):
        return [_substitute(v, f"{where}[{i}]", path, values) for i, v in enumerate(value)]
    if not isinstance(value, str):
        return value

    def one(m: re.Match) -> str:
        if m.group(1) not in values:
            known = ", ".join(values) or "none"
            raise ProfileError(f"{path}: {where} uses ${{{m.group(1)}}}, which is not in vars (declared: {known})")
        return values[m.group(1)]

    return _REF.sub(one, value)


def _replicas(path: Path, stage: str, value: object) -> int | None:
    """`replicas:` of a stage: a whole number 1..MAX_REPLICAS (or its text, from a variable); None if
    absent or empty (a variable left at "")."""
    if value is None or value == "":
        return None
    where = f"{path}: stages.{stage}.replicas"
    if stage not in REPLICABLE:
        why = NOT_REPLICABLE.get(stage, "it has no --replica mode")
        raise ProfileError(f"{where}: only {', '.join(REPLICABLE)} can run as replicas, not {stage} ({why})")
    if isinstance(value, str) and value.strip().isdigit():
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_REPLICAS:
        raise ProfileError(f"{where} must be a whole number from 1 to {MAX_REPLICAS}, got {value!r}")
    return value


def _cpus(path: Path, stage: str, value: object, replicas: int | None) -> list[tuple[int, ...]] | None:
    """`cpus:` of a stage: one entry per process (per replica), each a core or a list of cores;
    as text (from a variable) entries apart by commas, cores of one entry joined by `+` ("0,1", "0+1");
    None if absent or empty."""
    if value is None or value == "":
        return None
    where = f"{path}: stages.{stage}.cpus"
    n = replicas or 1
    example = "[0, 1] (replica 0 on core 0, replica 1 on core 1)" if replicas else "[1], or [[0, 1]] for two cores"
    if isinstance(value, str):  # from a variable: its own spelling
        example = "0,1 (replica 0 on core 0, replica 1 on core 1)" if replicas else "1, or 0+1 for two cores"
        value = [[w.strip() for w in item.split("+")] for item in value.split(",") if item.strip()]
        value = [[int(c) if c.isdigit() else c for c in item] for item in value]
    if not isinstance(value, list) or not value:
        raise ProfileError(f"{where} must be a list with one core or list of cores per process, e.g. {example}")
    out = []
    for i, item in enumerate(value):
        cores = item if isinstance(item, list) else [item]
        if not cores or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cores):
            raise ProfileError(f"{where}[{i}] must be a core number (0, 1, ...) or a list of them, got {item!r}")
        out.append(tuple(dict.fromkeys(cores)))
    if len(out) != n:
        what = f"{n} replica{'s' if n > 1 else ''}" if replicas else "1 process"
        raise ProfileError(f"{where}: {len(out)} entries for {what}; one core or list of cores per "
                           f"{'replica' if replicas else 'process'}, e.g. {example}")
    return out


def _hosts(path: Path, value: object) -> list[list[str]]:
    """`hosts:` as a list of groups: a list of name lists or `a+b` strings, or one string of
    `a+b` groups apart by spaces ("" = none: a process per stage)."""
    if value is None:
        return []
    if isinstance(value, str):
        value = value.split()
    if isinstance(value, list):
        groups = [g.split("+") if isinstance(g, str) else g for g in value]
        if all(isinstance(g, list) and g and all(isinstance(n, str) and n for n in g) for g in groups):
            return [[n.strip() for n in g] for g in groups]
    raise ProfileError(f"{path}: hosts must be a list of stage-name lists, e.g. [[pssg, reasoner, ranker]], "
                       f"or a string such as \"pssg+reasoner+ranker\", got {value!r}")


def load_profile(name_or_path: str, dataflow: Dataflow | None = None, sets: Mapping[str, str] | None = None,
                 environ: Mapping[str, str] | None = None) -> Profile:
    """A profile by name (`all`, `edge`, `ground`) or by path to a YAML file; its stage names are
    checked against `dataflow` (default: the shipped pipeline definition). `sets` are `--set`
    values of its variables; `environ` (default `os.environ`) supplies `NSL_NAME` ones."""
    flow = dataflow or pipeline()
    path = Path(name_or_path)
    if not path.suffix:
        path = PROFILE_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))
        raise ProfileError(f"no profile {name_or_path!r} (looked for {path}); known: {', '.join(known)}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ProfileError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("stages"), dict):
        raise ProfileError(f"{path}: expected a mapping with a 'stages' mapping")
    variables = _variables(path, data.get("vars"), sets or {}, os.environ if environ is None else environ)
    values = {v.name: v.value for v in variables}

    def sub(value: object, where: str) -> object:
        return _substitute(value, where, path, values)

    stages = []
    for name, entry in data["stages"].items():
        if name not in flow.start_order:
            raise ProfileError(f"{path}: unknown stage {name!r}; known: {', '.join(flow.start_order)}")
        entry = entry or {}
        if not isinstance(entry, dict):
            raise ProfileError(f"{path}: stages.{name} must be a mapping of {', '.join(_STAGE_FIELDS)}")
        unknown = [k for k in entry if k not in _STAGE_FIELDS]
        if unknown:
            raise ProfileError(f"{path}: stages.{name}: unknown field {unknown[0]!r}; a stage takes {', '.join(_STAGE_FIELDS)}")
        args = entry.get("args", [])
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise ProfileError(f"{path}: stages.{name}.args must be a list of strings")
        replicas = _replicas(path, name, sub(entry.get("replicas"), f"stages.{name}.replicas"))
        cpus = _cpus(path, name, sub(entry.get("cpus"), f"stages.{name}.cpus"), replicas)
        stages.append(StageEntry(name=name, listen=sub(entry.get("listen"), f"stages.{name}.listen"),
                                 args=sub(list(args), f"stages.{name}.args"), replicas=replicas, cpus=cpus))
    mode = data.get("mode", "peer")
    if mode not in ("peer", "client"):
        raise ProfileError(f"{path}: mode must be 'peer' or 'client', got {mode!r}")
    secrets = data.get("secrets")
    if secrets is not None and not isinstance(secrets, str):
        raise ProfileError(f"{path}: secrets must be a directory path, got {secrets!r}")
    offset = data.get("port_offset", 0)
    if not isinstance(offset, int) or isinstance(offset, bool):
        raise ProfileError(f"{path}: port_offset must be an integer, got {offset!r}")
    router_listen = data.get("router_listen") or []
    if isinstance(router_listen, str):
        router_listen = [router_listen]
    if not isinstance(router_listen, list) or not all(isinstance(e, str) for e in router_listen):
        raise ProfileError(f"{path}: router_listen must be an endpoint or a list of endpoints")
    router = data.get("router")
    if router is not None and not isinstance(router, str):
        raise ProfileError(f"{path}: router must be an endpoint, got {router!r}")
    hosts = _hosts(path, sub(data.get("hosts"), "hosts"))
    names = [e.name for e in stages]
    for i, group in enumerate(hosts):
        for n in group:
            if n not in names:
                raise ProfileError(f"{path}: hosts[{i}]: {n!r} is not a stage of this profile; stages: {', '.join(names)}")
            if n not in flow.inprocess:
                raise ProfileError(f"{path}: hosts[{i}]: {n} cannot run in a stage host; it holds {', '.join(flow.inprocess)}")
            if sum(n in g for g in hosts) > 1 or group.count(n) > 1:
                raise ProfileError(f"{path}: hosts[{i}]: stage {n!r} is in more than one place")
    return Profile(name=data.get("name", path.stem), vehicle=sub(data.get("vehicle", "uav0"), "vehicle"), mode=mode,
                   stages=stages, router=sub(router, "router"), router_listen=sub(router_listen, "router_listen"),
                   path=path, dataflow=dataflow, secrets=sub(secrets, "secrets"), port_offset=offset,
                   variables=variables, hosts=[list(g) for g in hosts])
