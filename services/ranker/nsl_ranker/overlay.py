"""Picture of one ranker decision: regions coloured by verdict, the touchdown point, the top reasons.

Pure: returns an RGB array; the caller writes it. Colours (RGB):
  chosen region        bright green fill, white outline
  passed the gate      light blue
  hazardous            red
  jittering            orange
  too small / too close to the rescue target   yellow
  not landable / not safe / unvalidated / no verdict   grey-blue
The touchdown point is a white cross in the clear disk (cyan circle), the nadir a small magenta
ring, a mission target a magenta cross with the rescue footprint outlined.
"""

from __future__ import annotations

import cv2
import numpy as np
from nsl_schemas.messages import Proposal

from .geometry import to_image
from .ranker import Evaluation

__all__ = ["draw_decision", "VERDICT_COLOURS"]

VERDICT_COLOURS: dict[str, tuple[int, int, int]] = {
    "chosen": (40, 255, 60),
    "passed": (60, 190, 255),
    "hazardous": (230, 30, 30),
    "jitter": (255, 140, 0),
    "too_small": (240, 220, 40),
    "footprint": (240, 220, 40),
    "other": (110, 120, 160),
}


def _verdict(ev, chosen: int | None) -> str:
    if ev.region_id == chosen:
        return "chosen"
    if ev.passed:
        return "passed"
    kind = ev.failures[0].kind
    return kind if kind in VERDICT_COLOURS else "other"


def draw_decision(rgb: np.ndarray, region_map: np.ndarray, evaluation: Evaluation, proposal: Proposal,
                  *, max_reasons: int = 8, alpha: float = 0.45) -> np.ndarray:
    """(H, W, 3) uint8 RGB frame + the newest decision -> (H + panel, W', 3) uint8 RGB picture.

    region_map: the PSSG's (h, w) uint16 map (any resolution; resized to the frame with nearest).
    The text panel under the frame holds the proposal's headline and its first `max_reasons` reasons.
    """
    h, w = rgb.shape[:2]
    rmap = region_map
    if rmap.shape != (h, w):
        rmap = cv2.resize(rmap, (w, h), interpolation=cv2.INTER_NEAREST)
    ids = list(evaluation.regions)
    lut = np.zeros((len(ids) + 1, 3), np.uint8)
    for i, rid in enumerate(ids):
        lut[i + 1] = VERDICT_COLOURS[_verdict(evaluation.regions[rid], evaluation.chosen)]
    colour = lut[np.clip(rmap, 0, len(ids))]
    painted = rmap > 0
    out = rgb.copy()
    out[painted] = (out[painted] * (1 - alpha) + colour[painted] * alpha).astype(np.uint8)
    # Region outlines make neighbouring regions of one verdict distinguishable.
    edges = cv2.morphologyEx(rmap, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    out[edges] = (out[edges] * 0.5).astype(np.uint8)
    if evaluation.chosen is not None:
        idx = ids.index(evaluation.chosen) + 1
        m = (rmap == idx).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, (255, 255, 255), 2)
    s = 1.0 / evaluation.scale  # region-map px -> frame px
    if evaluation.remembered is not None:
        # Hazards of earlier window frames the segmenter no longer shows, where they are now.
        _outline(out, evaluation.remembered, (255, 140, 0))
    if evaluation.relief is not None:
        _outline(out, evaluation.relief, (255, 255, 0))  # slopes and steps the relief cue saw
    if evaluation.footprint is not None:
        _outline(out, evaluation.footprint, (255, 0, 255))
    if evaluation.target_px is not None:
        tx, ty = (int(round(v)) for v in to_image(*evaluation.target_px, evaluation.scale))
        cv2.drawMarker(out, (tx, ty), (255, 0, 255), cv2.MARKER_TILTED_CROSS, 18, 2)
    nx, ny = (int(round(v)) for v in to_image(*evaluation.nadir_px, evaluation.scale))
    cv2.circle(out, (nx, ny), 5, (255, 0, 255), 1, cv2.LINE_AA)
    if proposal.status == "ok" and proposal.touchdown_px is not None:
        x, y = (int(round(v)) for v in proposal.touchdown_px)
        r_px = int(round((proposal.clearance_m or 0.0) / evaluation.gsd_m * s))
        if r_px > 0:
            cv2.circle(out, (x, y), r_px, (0, 230, 255), 2, cv2.LINE_AA)
        cv2.drawMarker(out, (x, y), (0, 0, 0), cv2.MARKER_CROSS, 26, 5)
        cv2.drawMarker(out, (x, y), (255, 255, 255), cv2.MARKER_CROSS, 24, 2)
    return _with_panel(out, _headline(proposal), proposal.reasons[:max_reasons])


def _outline(out: np.ndarray, mask: np.ndarray, colour: tuple[int, int, int]) -> None:
    """Draw the outline of (h, w) bool `mask` (any resolution: resized with nearest) on `out` in place."""
    h, w = out.shape[:2]
    m = mask.astype(np.uint8)
    if m.shape != (h, w):
        m = cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, colour, 2)


def _headline(p: Proposal) -> str:
    if p.status != "ok":
        return f"[{p.mission}] NO SAFE SITE (frame {p.frame_id})"
    x, y = p.touchdown_px
    return (f"[{p.mission}] region {p.region_id}: touchdown ({x:.0f}, {y:.0f}) px, clearance "
            f"{p.clearance_m:.1f} m, score {p.score:.2f} (frame {p.frame_id})")


def _wrap(text: str, width_px: int, scale: float) -> list[str]:
    (cw, _), _ = cv2.getTextSize("M", cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    per_line = max(20, int(width_px / (cw * 0.62)))
    lines, line = [], ""
    for word in text.split(" "):
        if line and len(line) + 1 + len(word) > per_line:
            lines.append(line)
            line = "    " + word
        else:
            line = f"{line} {word}" if line else word
    lines.append(line)
    return lines


def _with_panel(img: np.ndarray, headline: str, reasons: list[str]) -> np.ndarray:
    h, w = img.shape[:2]
    scale = max(0.4, min(0.6, w / 1400))
    lines = _wrap(headline, w - 16, scale)
    body = [ln for r in reasons for ln in _wrap("- " + _ascii(r), w - 16, scale)]
    step = int(22 * scale / 0.5)
    panel = np.full((step * (len(lines) + len(body)) + 12, w, 3), 24, np.uint8)
    y = step
    for ln in lines:
        cv2.putText(panel, _ascii(ln), (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
        y += step
    for ln in body:
        cv2.putText(panel, ln, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (210, 210, 210), 1, cv2.LINE_AA)
        y += step
    return np.vstack([img, panel])


def _ascii(text: str) -> str:
    # Hershey fonts draw ASCII only.
    return text.encode("ascii", "replace").decode("ascii")
