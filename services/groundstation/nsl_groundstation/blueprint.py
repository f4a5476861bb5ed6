"""The ground station's layout: one tab per vehicle.

Per vehicle, left to right: the camera image with the segmentation, every region's outline in its
verdict colour, labels only on the chosen site, the runners-up and the hazards near them, the
touchdown point, clearance circle and mission target; below it "why here, why not there" (the
ranker's answers as wrapped markdown). Then the PSSG graph coloured by verdict with its legend and
the decision / proof log; then mission and rule-set changes, the P(hazard) / P(safe) of the chosen
site and runners-up, and the latency plots and verdict table.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb
from nsl_schemas.keys import STAGES

from .translate import LEGEND, LEGEND_COLUMNS, EntityPaths

__all__ = ["vehicle_layout", "blueprint"]

# The proofs are long: give the body the room the entity path column would take.
_BODY_COLUMNS = rrb.TextLogColumns(text_log_columns=["LogLevel", "Body"])
# Plots show the last PLOT_FRAMES frames around the time cursor, not the whole flight: a viewer
# redraws every plot on each new row, and over the whole history that cost grows without bound.
PLOT_FRAMES = 300
_RECENT = rrb.VisibleTimeRange("frame", start=rrb.TimeRangeBoundary.cursor_relative(seq=-PLOT_FRAMES),
                               end=rrb.TimeRangeBoundary.cursor_relative(seq=0))


def _plot(name: str, origin: str, contents: list[str]) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin=origin, contents=contents, time_ranges=_RECENT)


def vehicle_layout(vehicle: str, stages: Sequence[str] = STAGES) -> rrb.Container:
    """Entity filters only allow `/**` at the end of a path, so the per-stage plots name each stage."""
    p = EntityPaths(vehicle)
    camera = rrb.Spatial2DView(
        name=f"{vehicle} camera: chosen site, runners-up, hazards near them", origin=p.camera,
        contents=["$origin/image", "$origin/segmentation", "$origin/regions", "$origin/focus", "$origin/chosen",
                  "$origin/touchdown", "$origin/clearance", "$origin/target"],
    )
    why = rrb.TextDocumentView(name=f"{vehicle} why here, why not there", origin=p.why)
    graph = rrb.GraphView(name=f"{vehicle} PSSG coloured by verdict", origin=p.root,
                          contents=[p.graph, p.graph_focus])
    rows = -(-len(LEGEND) // LEGEND_COLUMNS)
    legend = rrb.Spatial2DView(name="legend", origin=p.legend,
                               visual_bounds=rrb.VisualBounds2D(x_range=[-150.0, 150.0 + 300.0 * (LEGEND_COLUMNS - 1)],
                                                                y_range=[-25.0, 40.0 * rows + 5.0]))
    proofs = rrb.TextLogView(name=f"{vehicle} decisions and proofs (log)", origin=p.proposal,
                             contents=[p.reasons, p.proofs], columns=_BODY_COLUMNS)
    since_capture = _plot("since capture (ms)", p.root, [p.since_capture(s) for s in stages])
    compute = _plot("stage compute (ms)", p.root, [p.compute(s) for s in stages])
    health = _plot("stage latency p50 / p95 (ms, health)", p.root, [p.stage_latency(s) for s in stages])
    counts = _plot("dropped / errors (health)", p.root, [p.stage_counts(s) for s in stages])
    verdicts = _plot("P(hazard) / P(safe): chosen site and runners-up", p.verdicts,
                     ["$origin/**", f"- {p.verdict_table}"])
    table = rrb.TextDocumentView(name="verdicts", origin=p.verdict_table)
    events = rrb.TextLogView(name="mission and rule-set changes", origin=p.events, columns=_BODY_COLUMNS)
    logs = rrb.TextLogView(name="gateway, health, warnings", origin=p.root,
                           contents=[p.gateway_status, p.health_log, p.warnings, p.mission])
    vehicle_state = _plot("altitude (m) / attitude (deg) / score", p.root, [p.altitude, p.attitude, p.score])
    return rrb.Horizontal(
        rrb.Vertical(camera, why, row_shares=[3, 3]),
        rrb.Vertical(graph, legend, proofs, row_shares=[4, 1, 2]),
        rrb.Vertical(
            rrb.Tabs(events, logs, active_tab=0),
            verdicts,
            rrb.Tabs(since_capture, compute, health, counts, vehicle_state, table, active_tab=0),
            row_shares=[2, 2, 2],
        ),
        column_shares=[3, 3, 2],
        name=vehicle,
    )


def blueprint(vehicles: Sequence[str]) -> rrb.Blueprint:
    """One tab per vehicle (a single vehicle gets its layout directly); the time panel on `frame`."""
    layouts = [vehicle_layout(v) for v in vehicles] or [vehicle_layout("uav0")]
    root = layouts[0] if len(layouts) == 1 else rrb.Tabs(*layouts, active_tab=0)
    return rrb.Blueprint(root, rrb.TimePanel(timeline="frame"), rrb.SelectionPanel(expanded=False),
                         collapse_panels=False)
