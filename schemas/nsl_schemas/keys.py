"""Zenoh key expressions (docs/DESIGN.md#messages): every stage builds its keys here and nowhere else."""

from __future__ import annotations

import re
from typing import Final

__all__ = ["DEFAULT_VEHICLE", "STAGES", "Keys", "keys_for", "vehicle_of", "downlink_selectors"]

DEFAULT_VEHICLE: Final[str] = "uav0"
_VEHICLE_RE = re.compile(r"^[A-Za-z0-9_-]+$")


class Keys:
    """The key expressions of one vehicle."""

    def __init__(self, vehicle: str = DEFAULT_VEHICLE) -> None:
        if not _VEHICLE_RE.match(vehicle):
            raise ValueError(f"vehicle id {vehicle!r} must match {_VEHICLE_RE.pattern} (it is part of a key expression)")
        self.vehicle = vehicle
        root = f"nsl/{vehicle}"
        self.root = root
        self.frame = f"{root}/camera/frame"
        self.labels = f"{root}/segmenter/labels"
        self.graph = f"{root}/pssg/graph"
        self.assessment = f"{root}/reasoner/assessment"
        self.proposal = f"{root}/ranker/proposal"
        # The ground link's light stream (docs/DESIGN.md#deployment): under the publishing stage's
        # own keys, so the router's access control needs no new identity.
        self.thumbnail = f"{root}/camera/thumbnail"
        self.digest = f"{root}/ranker/digest"
        self.gateway_status = f"{root}/gateway/status"
        self.telemetry = f"{root}/vehicle/telemetry"
        self.mission = f"{root}/mission"
        # The ranker's side: what it runs (an acknowledgement per mission received, queryable) and why.
        self.mission_status = f"{root}/ranker/mission"
        self.why = f"{root}/ranker/why"
        # Commands from the ground live under mission/** and rules/**: the router's access control
        # lets only the ground's identity put or query there (docs/SECURITY.md).
        self.rules = f"{root}/rules"
        # The reasoner's side of a rule swap: the RuleSet in force, put on every swap and queryable.
        self.rules_in_force = f"{root}/reasoner/rules"
        self.alive_all = f"{root}/alive/*"

    def health(self, stage: str) -> str:
        return f"{self.root}/{stage}/health"

    def alive(self, stage: str) -> str:
        return f"{self.root}/alive/{stage}"

    def downlink(self) -> tuple[str, ...]:
        """The keys the ground subscribes to by default (the light set; health is queried, liveliness followed)."""
        return (self.proposal, self.digest, self.thumbnail, self.gateway_status, self.telemetry, self.mission)

    def __repr__(self) -> str:
        return f"Keys({self.vehicle!r})"


def keys_for(vehicle: str = DEFAULT_VEHICLE) -> Keys:
    return Keys(vehicle)


ALL_VEHICLES: Final[str] = "nsl/*/**"


def downlink_selectors(vehicle: str | None = None) -> tuple[str, ...]:
    """`Keys.downlink` of one vehicle, or (None) the same keys of every vehicle (`nsl/*/...`)."""
    if vehicle is not None:
        return Keys(vehicle).downlink()
    probe = Keys("v")
    return tuple("nsl/*/" + key.removeprefix(probe.root + "/") for key in probe.downlink())


def vehicle_of(key: str) -> str:
    """The vehicle id in a key expression `nsl/{v}/...`; raises ValueError for a foreign key."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != "nsl":
        raise ValueError(f"key {key!r} is not under nsl/{{vehicle}}/")
    return parts[1]


STAGES: Final[tuple[str, ...]]  # provided by __getattr__ below


def __getattr__(name: str) -> tuple[str, ...]:
    # STAGES, the dataflow's stages in order, comes from the pipeline definition (pipeline.yaml),
    # read on first use: importing nsl_schemas for the taxonomy alone needs no YAML.
    if name == "STAGES":
        from .dataflow import pipeline

        return pipeline().stage_names
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
