"""Attributes of the PSSG vocabulary (docs/DESIGN.md#scene-graph; names from nsl_schemas.vocab.ATTRIBUTES) as probabilities.

Notation: sigma(x) = 1 / (1 + exp(-x)); pi = the region's mean class posterior (NUM_CLASSES,);
T(pi) = sum_c pi_c T[c] for a per-class prior table T of nsl_pssg.config.DEFAULT_PRIORS;
P_dyn(pi), P_haz(pi) = posterior mass of taxonomy.DYNAMIC, taxonomy.HAZARD classes;
H = entropy of pi / ln(NUM_CLASSES) in [0, 1]. Constants are PssgConfig defaults.

is_large_area     = sigma(ln(A / (1.5 F)) / 0.35)
                    A = area (m2), F = pi * 2.0^2 = 12.6 m2 the safe zone's clearance disk: 0.5 at 18.8 m2,
                    0.88 at 37.7 m2, 0.24 at 12.6 m2.
is_regular_shape  = sigma((q - 0.8) / 0.06),  q = 0.5 solidity + 0.3 rectangularity + 0.2 compactness
                    (axis-aligned square 0.93, disk 0.88, a fat L 0.17, a comb 0.001).
is_flat_surface   = flat(pi) * s * (1 - f),   s = sigma((10 - slope_deg) / 2) when a height map is
                    given, else s = sqrt(t) (texture factor t below) when no relief cue is given either,
                    else 1; f = relief_fraction, the region's mean P(not flat) from the relief cue
                    (nsl_pssg.relief; 0 without one); descriptor `flatness`.
is_stable_surface = stable(pi)   (the landing surfaces 1.0, roof 0.7, rocks 0.4, water 0, ...).
is_moving         = P_dyn(pi) * sigma((v - 0.8) / 0.2),  v = tracked speed (m/s) after ego-motion
                    compensation: net displacement over the track's motion history (up to the
                    smoothing window) minus 1 work px of jitter, over the elapsed time; without a
                    motion history (new track, untrusted ego-motion, region touching the image
                    border): P_dyn(pi) * 0.5.
is_smooth_surface = smooth(pi) * t,  t = sigma((18 - g) / 4) with g the mean Sobel gradient magnitude
                    (grey levels per work px) of the region's interior when `rgb` is given, else
                    t = 1 - 0.5 H (posterior entropy as the texture proxy); descriptor `texture` = 1 - t.
is_accessible     = 1 - sigma((e - 0.6) / 0.08),  e = max(sum_b f_ab P_haz(pi_b), max over regions b
                    enclosing a of P_haz(pi_b)): the hazard-enclosed fraction of the boundary (f_ab = share
                    of a's boundary on neighbour b; image-border edges count as open).

The tracker then averages every attribute but is_moving over the track's last `window` frames.
"""

from __future__ import annotations

import math

import numpy as np
from nsl_schemas.taxonomy import NUM_CLASSES
from nsl_schemas.vocab import ATTRIBUTES

from .config import PssgConfig
from .regions import RegionSet
from .relations import NeighbourFeatures, sigmoid

__all__ = ["ATTR_INDEX", "entropy", "static_attributes", "moving_probability"]

ATTR_INDEX: dict[str, int] = {name: i for i, name in enumerate(ATTRIBUTES)}


def entropy(post: np.ndarray) -> np.ndarray:
    """(N, C) posteriors -> (N,) entropy normalised to [0, 1] by ln C."""
    p = np.clip(post, 1e-12, 1.0)
    return -(p * np.log(p)).sum(axis=1) / math.log(NUM_CLASSES)


def static_attributes(
    rs: RegionSet,
    post: np.ndarray,
    desc: dict[str, np.ndarray],
    nf: NeighbourFeatures,
    enclosed: tuple[np.ndarray, np.ndarray],
    cfg: PssgConfig,
) -> np.ndarray:
    """(N, len(ATTRIBUTES)) attribute probabilities of one frame; the is_moving column is left 0.

    Adds `entropy`, `texture`, `flatness`, `hazard_enclosure` and `confidence` to `desc` (in place).
    """
    N = rs.n
    out = np.zeros((N, len(ATTRIBUTES)))
    if N == 0:
        for k in ("entropy", "texture", "flatness", "hazard_enclosure", "confidence"):
            desc[k] = np.zeros(0)
        return out
    H = entropy(post)
    if "grad_mean" in desc:
        t = sigmoid((cfg.texture_g0 - desc["grad_mean"]) / cfg.texture_scale)
    else:
        t = 1.0 - cfg.entropy_weight * H
    if "slope_deg" in desc:
        s = sigmoid((cfg.max_slope_deg - desc["slope_deg"]) / cfg.slope_scale_deg)
    elif "relief_fraction" in desc:
        s = 1.0  # the relief cue measures flatness; the texture proxy stands in only without one
    else:
        s = np.sqrt(t)
    flat = (post @ cfg.table("flat")) * s
    if "relief_fraction" in desc:
        flat = flat * (1.0 - desc["relief_fraction"])
    haz = post @ cfg.hazard_mask
    e = np.bincount(nf.a, weights=nf.f_ab * haz[nf.b], minlength=N) if nf.a.size else np.zeros(N)
    cb, ca = enclosed
    if cb.size:
        enc = np.zeros(N)
        np.maximum.at(enc, ca, haz[cb])
        e = np.maximum(e, enc)
    e = np.clip(e, 0.0, 1.0)
    q = (cfg.regular_weights[0] * desc["solidity"] + cfg.regular_weights[1] * desc["rectangularity"]
         + cfg.regular_weights[2] * desc["compactness"])
    area = np.maximum(rs.area_m2, 1e-12)
    out[:, ATTR_INDEX["is_large_area"]] = sigmoid(np.log(area / (cfg.large_factor * cfg.footprint_m2)) / cfg.large_log_scale)
    out[:, ATTR_INDEX["is_regular_shape"]] = sigmoid((q - cfg.regular_q0) / cfg.regular_scale)
    out[:, ATTR_INDEX["is_flat_surface"]] = flat
    out[:, ATTR_INDEX["is_stable_surface"]] = post @ cfg.table("stable")
    out[:, ATTR_INDEX["is_smooth_surface"]] = (post @ cfg.table("smooth")) * t
    out[:, ATTR_INDEX["is_accessible"]] = 1.0 - sigmoid((e - cfg.access_e0) / cfg.access_scale)
    desc["entropy"] = H
    desc["texture"] = 1.0 - t
    desc["flatness"] = flat
    desc["hazard_enclosure"] = e
    desc["confidence"] = post.max(axis=1)
    return np.clip(out, 0.0, 1.0)


def moving_probability(post: np.ndarray, speed_mps: np.ndarray, known: np.ndarray, cfg: PssgConfig) -> np.ndarray:
    """(N,) is_moving from the dynamic-class mass and the tracked speed (m/s) where `known`."""
    p_dyn = post @ cfg.dynamic_mask if post.size else np.zeros(0)
    moving = sigmoid((speed_mps - cfg.moving_v0_mps) / cfg.moving_scale_mps)
    return np.clip(p_dyn * np.where(known, moving, cfg.moving_prior), 0.0, 1.0)
