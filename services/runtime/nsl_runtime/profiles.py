"""Deployment profiles (`deploy/profiles/*.yaml`) -> the processes `nsl stack up` starts.

A profile names the vehicle, the Zenoh mode and, per stage, its listen endpoint and extra
arguments. In peer mode without a router every stage connects to every other stage's listen
endpoint (a full mesh on loopback); in client mode every stage connects to the router.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .supervisor import ChildSpec, python_argv

__all__ = ["Profile", "ProfileError", "load_profile", "PROFILE_DIR", "PIPELINE_ORDER"]

PROFILE_DIR = Path(__file__).resolve().parents[3] / "deploy" / "profiles"
# Downstream first, so every subscriber exists before the camera starts sending.
PIPELINE_ORDER = ("router", "ground", "gateway", "ranker", "reasoner", "pssg", "segmenter", "camera")
_KNOWN = frozenset(PIPELINE_ORDER)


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

    def children(self, extra: dict[str, list[str]] | None = None, only: set[str] | None = None) -> list[ChildSpec]:
        """One ChildSpec per stage; `extra[stage]` appends arguments (e.g. the demo's frame budget)."""
        extra = extra or {}
        listens = {s.name: s.listen for s in self.stages if s.listen}
        specs = []
        for s in sorted(self.stages, key=lambda e: PIPELINE_ORDER.index(e.name)):
            if only is not None and s.name not in only:
                continue
            if s.name == "router":
                argv = python_argv("stack", "router", "--listen", self.router_listen or self.router or "tcp/0.0.0.0:7447")
            else:
                net: list[str] = []
                if self.mode == "client":
                    if not self.router:
                        raise ProfileError(f"profile {self.name}: client mode needs a 'router' endpoint")
                    net += ["--mode", "client", "--connect", self.router]
                else:
                    net += ["--mode", "peer"]
                    if s.listen:
                        net += ["--listen", s.listen]
                    for other, ep in listens.items():
                        if other != s.name:
                            net += ["--connect", ep]
                cmd = ["ground", "view"] if s.name == "ground" else ["stage", "run", s.name]
                argv = python_argv(*cmd, "--vehicle", self.vehicle, *net, *s.args, *extra.get(s.name, []))
            specs.append(ChildSpec(name=s.name, argv=argv))
        return specs


def load_profile(name_or_path: str) -> Profile:
    """A profile by name (`all`, `edge`, `ground`) or by path to a YAML file."""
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
        if name not in _KNOWN:
            raise ProfileError(f"{path}: unknown stage {name!r}; known: {', '.join(PIPELINE_ORDER)}")
        entry = entry or {}
        args = entry.get("args", [])
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise ProfileError(f"{path}: stages.{name}.args must be a list of strings")
        stages.append(StageEntry(name=name, listen=entry.get("listen"), args=list(args)))
    mode = data.get("mode", "peer")
    if mode not in ("peer", "client"):
        raise ProfileError(f"{path}: mode must be 'peer' or 'client', got {mode!r}")
    return Profile(name=data.get("name", path.stem), vehicle=data.get("vehicle", "uav0"), mode=mode, stages=stages,
                   router=data.get("router"), router_listen=data.get("router_listen"), path=path)
