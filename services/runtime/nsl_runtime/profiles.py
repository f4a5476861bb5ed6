"""Deployment profiles (`profile_files/*.yaml`, linked as deploy/profiles) -> the processes `nsl stack up` starts.

A profile names the vehicle, the Zenoh mode and, per stage, its listen endpoint and extra
arguments. In peer mode without a router every stage connects to every other stage's listen
endpoint (a full mesh on loopback); in client mode every stage connects to the router. Which
names a profile may use, the order they start in and the command that starts each come from the
pipeline definition (`nsl_schemas.dataflow`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml
from nsl_schemas.dataflow import Dataflow, pipeline

from .supervisor import ChildSpec

__all__ = ["Profile", "ProfileError", "load_profile", "PROFILE_DIR"]

# Shipped in the package, so an installed runtime never looks for the repository's deploy/ folder.
PROFILE_DIR = Path(__file__).resolve().parent / "profile_files"


class ProfileError(ValueError):
    pass


@dataclass
class StageEntry:
    name: str
    listen: str | None = None
    args: list[str] = field(default_factory=list)


@dataclass
class Profile:
    name: str
    vehicle: str
    mode: str
    stages: list[StageEntry]
    router: str | None = None
    router_listen: str | None = None
    path: Path | None = None
    # The pipeline definition behind the stage names and commands (None: the shipped one).
    dataflow: Dataflow | None = None
    # Credentials from `nsl secure provision`: a directory, relative ones under default_secrets_dir().
    secrets: str | None = None
    # Added to every port of the profile's endpoints, so two deployments on one host stay apart.
    port_offset: int = 0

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
        if not f.is_file():
            raise ProfileError(f"profile {self.name}: no credentials {f}; run `nsl secure provision` first "
                               "(docs/SECURITY.md)")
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

    def security(self) -> str:
        """One line for `nsl stack up`: how this profile's links are protected."""
        if self.secrets_dir() is not None:
            return f"mutual TLS + access control, credentials in {self.secrets_dir()}"
        return "PLAIN Zenoh on loopback: no encryption, authentication or access control (local use only)"

    def children(self, extra: dict[str, list[str]] | None = None, only: set[str] | None = None) -> list[ChildSpec]:
        """One ChildSpec per stage; `extra[stage]` appends arguments (e.g. the demo's frame budget)."""
        extra = extra or {}
        flow = self.dataflow or pipeline()
        listens = {s.name: self.endpoint(s.listen) for s in self.stages if s.listen}
        router = self.endpoint(self.router)
        specs = []
        for s in sorted(self.stages, key=lambda e: flow.start_order.index(e.name)):
            if only is not None and s.name not in only:
                continue
            if s.name == "router":
                listen = self.endpoint(self.router_listen) or router
                if not listen:
                    raise ProfileError(f"profile {self.name}: a router stage needs 'router_listen' or 'router'")
                argv = flow.argv("router", "--listen", listen, *self._credential("router"))
            else:
                net: list[str] = []
                if self.mode == "client":
                    if not router:
                        raise ProfileError(f"profile {self.name}: client mode needs a 'router' endpoint")
                    net += ["--mode", "client", "--connect", router]
                else:
                    net += ["--mode", "peer"]
                    if s.listen:
                        net += ["--listen", listens[s.name]]
                    for other, ep in listens.items():
                        if other != s.name:
                            net += ["--connect", ep]
                net += self._credential(s.name)
                args = [*s.args, *extra.get(s.name, [])]
                if s.name == "gateway":
                    args += self._signing(args)
                argv = flow.argv(s.name, "--vehicle", self.vehicle, *net, *args)
            specs.append(ChildSpec(name=s.name, argv=argv))
        return specs


def load_profile(name_or_path: str, dataflow: Dataflow | None = None) -> Profile:
    """A profile by name (`all`, `edge`, `ground`) or by path to a YAML file; its stage names are
    checked against `dataflow` (default: the shipped pipeline definition)."""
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
    stages = []
    for name, entry in data["stages"].items():
        if name not in flow.start_order:
            raise ProfileError(f"{path}: unknown stage {name!r}; known: {', '.join(flow.start_order)}")
        entry = entry or {}
        args = entry.get("args", [])
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise ProfileError(f"{path}: stages.{name}.args must be a list of strings")
        stages.append(StageEntry(name=name, listen=entry.get("listen"), args=list(args)))
    mode = data.get("mode", "peer")
    if mode not in ("peer", "client"):
        raise ProfileError(f"{path}: mode must be 'peer' or 'client', got {mode!r}")
    secrets = data.get("secrets")
    if secrets is not None and not isinstance(secrets, str):
        raise ProfileError(f"{path}: secrets must be a directory path, got {secrets!r}")
    offset = data.get("port_offset", 0)
    if not isinstance(offset, int) or isinstance(offset, bool):
        raise ProfileError(f"{path}: port_offset must be an integer, got {offset!r}")
    return Profile(name=data.get("name", path.stem), vehicle=data.get("vehicle", "uav0"), mode=mode, stages=stages,
                   router=data.get("router"), router_listen=data.get("router_listen"), path=path, dataflow=dataflow,
                   secrets=secrets, port_offset=offset)
