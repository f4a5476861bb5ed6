"""Ranker configuration: the gate's bounds and each mission's thresholds and weights.

The shipped defaults live in `missions.yaml` beside this module; a user file is merged over them
key by key, so it only needs the keys it changes. `RankerConfig.load(path)` validates everything
and raises `ConfigError` naming the file and the dotted key that is wrong.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Final

import yaml
from nsl_schemas.taxonomy import CLASS_ID

__all__ = [
    "ConfigError",
    "FEATURES",
    "MISSION_MODES",
    "WindowConfig",
    "JitterConfig",
    "FeatureConfig",
    "ProposalConfig",
    "HazardConfig",
    "MissionConfig",
    "RankerConfig",
    "default_config_path",
]

# The features b_k(v) of Eq. 2, in the order reasons list them.
FEATURES: Final[tuple[str, ...]] = ("area", "clearance", "safety", "centre", "rescue", "manoeuvre")
MISSION_MODES: Final[tuple[str, ...]] = ("safe", "emergency", "rescue")


class ConfigError(ValueError):
    """A configuration value that is missing, of the wrong type or out of range; names file and key."""


@dataclass(frozen=True)
class WindowConfig:
    frames: int = 5
    min_presence: float = 1.0
    max_gap_s: float = 2.0


@dataclass(frozen=True)
class JitterConfig:
    centroid_frac: float = 0.25
    centroid_alt_frac: float = 0.02
    min_shift_m: float = 0.5
    area_frac: float = 0.35
    ego_motion: bool = True
    skip_clipped: bool = True


@dataclass(frozen=True)
class FeatureConfig:
    area_ref_m2: float = 200.0
    clearance_ref_m: float = 6.0
    distance_ref_m: float = 15.0
    manoeuvre_ref_m: float = 30.0


@dataclass(frozen=True)
class HazardConfig:
    """How the gate reads P(hazard): `region` as given, or `localised` (see nsl_ranker.hazard)."""

    scope: str = "localised"
    proximity_rules: frozenset[str] = frozenset()
    proximity_relations: frozenset[str] = frozenset({"near_to", "contain"})
    geometric_rules: frozenset[str] = frozenset()
    moving_margin_m: float = 1.0
    # Class ids whose pixels in any window frame, carried into the newest frame by the camera's
    # motion, are kept off like the newest frame's (the pixel-level reading of "never hazardous over T").
    memory_classes: frozenset[int] = frozenset()


@dataclass(frozen=True)
class ProposalConfig:
    validity_s: float = 1.0
    max_candidates: int = 10
    switch_margin: float = 0.05
    touchdown_tolerance_m: float = 0.25
    hold_site: bool = True
    hold_margin: float | None = None  # None: no score ever displaces the held point, only a failure at it
    hold_shift_m: float = 1.0
    hold_unseen_s: float = 5.0
    divert_m: float | None = 5.0


@dataclass(frozen=True)
class MissionConfig:
    """One mission's gate thresholds and Eq. 2 weights (raw; `normalised_weights` sums to 1)."""

    name: str
    hazard_threshold: float
    min_safe: float
    min_landable: float
    min_clearance_m: float
    weights: dict[str, float]
    clearance_cap_m: float | None = None
    target_radius_m: float = 2.0
    standoff_m: float = 1.0

    def with_weights(self, overrides: dict[str, float]) -> MissionConfig:
        """A copy with some weights replaced; raises ConfigError on unknown names or negative values."""
        weights = dict(self.weights)
        for key, value in overrides.items():
            if key not in FEATURES:
                raise ConfigError(f"mission {self.name}: unknown weight {key!r}; known: {', '.join(FEATURES)}")
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"mission {self.name}: weight {key!r} must be a number >= 0, got {value!r}")
            weights[key] = float(value)
        if sum(weights.values()) <= 0:
            raise ConfigError(f"mission {self.name}: the weights sum to 0")
        return MissionConfig(**{**self.__dict__, "weights": weights})

    def normalised_weights(self) -> dict[str, float]:
        total = sum(self.weights.values())
        return {k: self.weights.get(k, 0.0) / total for k in FEATURES}


@dataclass(frozen=True)
class RankerConfig:
    window: WindowConfig = field(default_factory=WindowConfig)
    jitter: JitterConfig = field(default_factory=JitterConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    proposal: ProposalConfig = field(default_factory=ProposalConfig)
    hazard: HazardConfig = field(default_factory=HazardConfig)
    border_is_boundary: bool = True
    clearance_across_regions: bool = True
    default_mission: str = "safe"
    missions: dict[str, MissionConfig] = field(default_factory=dict)
    source: str = "<defaults>"

    @classmethod
    def default(cls) -> RankerConfig:
        """The shipped `missions.yaml`."""
        return cls.load(None)

    @classmethod
    def load(cls, path: str | Path | None = None) -> RankerConfig:
        """Shipped defaults, with the YAML file at `path` (if given) merged over them key by key."""
        raw = _read_yaml(default_config_path(), "shipped missions.yaml")
        source = str(default_config_path())
        if path is not None:
            user = _read_yaml(Path(path), str(path))
            raw = _merge(raw, user)
            source = str(path)
        return cls.from_dict(raw, source=source)

    @classmethod
    def from_dict(cls, raw: dict[str, Any], *, source: str = "<dict>") -> RankerConfig:
        """Validate a complete configuration mapping (the shape of missions.yaml)."""
        r = _Reader(raw, source)
        window = WindowConfig(
            frames=r.int_("window.frames", lo=1),
            min_presence=r.float_("window.min_presence", lo=0.0, hi=1.0),
            max_gap_s=r.float_("window.max_gap_s", lo=0.0),
        )
        jitter = JitterConfig(
            centroid_frac=r.float_("jitter.centroid_frac", lo=0.0),
            centroid_alt_frac=r.float_("jitter.centroid_alt_frac", lo=0.0),
            min_shift_m=r.float_("jitter.min_shift_m", lo=0.0),
            area_frac=r.float_("jitter.area_frac", lo=0.0, hi=1.0),
            ego_motion=r.bool_("jitter.ego_motion"),
            skip_clipped=r.bool_("jitter.skip_clipped"),
        )
        features = FeatureConfig(
            area_ref_m2=r.float_("features.area_ref_m2", lo=1e-9),
            clearance_ref_m=r.float_("features.clearance_ref_m", lo=1e-9),
            distance_ref_m=r.float_("features.distance_ref_m", lo=1e-9),
            manoeuvre_ref_m=r.float_("features.manoeuvre_ref_m", lo=1e-9),
        )
        proposal = ProposalConfig(
            validity_s=r.float_("proposal.validity_s", lo=0.0),
            max_candidates=r.int_("proposal.max_candidates", lo=0),
            switch_margin=r.float_("proposal.switch_margin", lo=0.0),
            touchdown_tolerance_m=r.float_("proposal.touchdown_tolerance_m", lo=0.0),
            hold_site=r.bool_("proposal.hold_site"),
            hold_margin=(None if r.get("proposal.hold_margin", None) is None
                         else r.float_("proposal.hold_margin", lo=0.0)),
            hold_shift_m=r.float_("proposal.hold_shift_m", lo=0.0, default=1.0),
            hold_unseen_s=r.float_("proposal.hold_unseen_s", lo=0.0, default=5.0),
            divert_m=(None if r.get("proposal.divert_m", 5.0) is None else r.float_("proposal.divert_m", lo=0.0,
                                                                                    default=5.0)),
        )
        scope = r.get("hazard.scope")
        if scope not in ("region", "localised"):
            raise ConfigError(f"{source}: hazard.scope must be 'region' or 'localised', got {scope!r}")
        hazard = HazardConfig(
            scope=scope,
            proximity_rules=r.names("hazard.proximity_rules"),
            proximity_relations=r.names("hazard.proximity_relations"),
            geometric_rules=r.names("hazard.geometric_rules"),
            moving_margin_m=r.float_("hazard.moving_margin_m", lo=0.0),
            memory_classes=r.class_ids("hazard.memory_classes", default=[]),
        )
        missions_raw = r.get("missions")
        if not isinstance(missions_raw, dict):
            raise ConfigError(f"{source}: 'missions' must be a mapping of mission name -> settings")
        missions: dict[str, MissionConfig] = {}
        for name in MISSION_MODES:
            if name not in missions_raw:
                raise ConfigError(f"{source}: missions.{name} is missing (need {', '.join(MISSION_MODES)})")
        for name in missions_raw:
            if name not in MISSION_MODES:
                raise ConfigError(f"{source}: unknown mission {name!r}; known: {', '.join(MISSION_MODES)}")
            p = f"missions.{name}"
            weights_raw = r.get(f"{p}.weights")
            if not isinstance(weights_raw, dict):
                raise ConfigError(f"{source}: {p}.weights must be a mapping of feature -> weight")
            weights = {k: 0.0 for k in FEATURES}
            for key in weights_raw:
                if key not in FEATURES:
                    raise ConfigError(f"{source}: {p}.weights.{key}: unknown feature; known: {', '.join(FEATURES)}")
                weights[key] = r.float_(f"{p}.weights.{key}", lo=0.0)
            if sum(weights.values()) <= 0:
                raise ConfigError(f"{source}: {p}.weights sum to 0")
            cap = r.get(f"{p}.clearance_cap_m", None)
            missions[name] = MissionConfig(
                name=name,
                hazard_threshold=r.float_(f"{p}.hazard_threshold", lo=0.0, hi=1.0),
                min_safe=r.float_(f"{p}.min_safe", lo=0.0, hi=1.0),
                min_landable=r.float_(f"{p}.min_landable", lo=0.0, hi=1.0),
                min_clearance_m=r.float_(f"{p}.min_clearance_m", lo=0.0),
                weights=weights,
                clearance_cap_m=None if cap is None else r.float_(f"{p}.clearance_cap_m", lo=0.0),
                target_radius_m=r.float_(f"{p}.target_radius_m", lo=0.0, default=2.0),
                standoff_m=r.float_(f"{p}.standoff_m", lo=0.0, default=1.0),
            )
        default_mission = r.get("default_mission", "safe")
        if default_mission not in MISSION_MODES:
            raise ConfigError(f"{source}: default_mission {default_mission!r} is not one of {', '.join(MISSION_MODES)}")
        return cls(
            window=window,
            jitter=jitter,
            features=features,
            proposal=proposal,
            hazard=hazard,
            border_is_boundary=r.bool_("clearance.border_is_boundary"),
            clearance_across_regions=r.bool_("clearance.across_regions"),
            default_mission=default_mission,
            missions=missions,
            source=source,
        )

    def mission(self, name: str) -> MissionConfig:
        try:
            return self.missions[name]
        except KeyError:
            raise ConfigError(f"unknown mission {name!r}; known: {', '.join(self.missions)}") from None


def default_config_path() -> Path:
    return Path(str(resources.files("nsl_ranker").joinpath("missions.yaml")))


def _read_yaml(path: Path, what: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read mission config {what}: {exc.strerror or exc}") from None
    # A deep copy of the parsed text: the pure-Python YAML parser takes ~150 ms for missions.yaml,
    # and the evaluation harness builds a ranker for every scenario run.
    return copy.deepcopy(_parse_yaml(text, what))


@functools.lru_cache(maxsize=16)
def _parse_yaml(text: str, what: str) -> dict[str, Any]:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{what}: the top level must be a mapping, got {type(data).__name__}")
    return data


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


_MISSING = object()


class _Reader:
    """Typed look-ups by dotted key with errors that name the source and the key."""

    def __init__(self, raw: dict[str, Any], source: str) -> None:
        self.raw, self.source = raw, source

    def get(self, key: str, default: Any = _MISSING) -> Any:
        node: Any = self.raw
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                if default is _MISSING:
                    raise ConfigError(f"{self.source}: {key} is missing")
                return default
            node = node[part]
        return node

    def float_(self, key: str, *, lo: float | None = None, hi: float | None = None, default: Any = _MISSING) -> float:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{self.source}: {key} must be a finite number, got {value!r}")
        if lo is not None and value < lo or hi is not None and value > hi:
            raise ConfigError(f"{self.source}: {key} = {value} is outside [{lo}, {hi if hi is not None else 'inf'}]")
        return float(value)

    def int_(self, key: str, *, lo: int | None = None) -> int:
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self.source}: {key} must be an integer, got {value!r}")
        if lo is not None and value < lo:
            raise ConfigError(f"{self.source}: {key} = {value} must be >= {lo}")
        return value

    def names(self, key: str) -> frozenset[str]:
        value = self.get(key)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{self.source}: {key} must be a list of names, got {value!r}")
        return frozenset(value)

    def class_ids(self, key: str, default: list[str] | None = None) -> frozenset[int]:
        value = self.get(key, default)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{self.source}: {key} must be a list of class names, got {value!r}")
        unknown = [v for v in value if v not in CLASS_ID]
        if unknown:
            raise ConfigError(f"{self.source}: {key}: unknown class {unknown[0]!r}; known: {', '.join(CLASS_ID)}")
        return frozenset(CLASS_ID[v] for v in value)

    def bool_(self, key: str) -> bool:
        value = self.get(key)
        if not isinstance(value, bool):
            raise ConfigError(f"{self.source}: {key} must be true or false, got {value!r}")
        return value
