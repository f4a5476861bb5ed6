# NeuroSymLand ranker configuration: multi-frame gate (seed paper Eq. 1) and mission ranking (Eq. 2).
# Copy this file, edit it and pass it with `nsl site assess --missions FILE` (or RankerConfig.load(path)).
# Every key is optional in a user file: missing keys keep the values shown here.
# Units: metres (m), square metres (m2), seconds (s); probabilities in [0, 1].

window:
  frames: 5             # T: the gate looks at the last T assessments
  min_presence: 0.6     # a region must appear in at least this fraction of the window's frames (tracks drop out)
  max_gap_s: 2.0        # frames further apart than this (capture stamps) restart the window

jitter:                 # per consecutive pair of window frames the region appears in
  centroid_frac: 0.25   # allowed centroid shift, as a fraction of the region's equivalent diameter ...
  centroid_alt_frac: 0.02  # ... plus this many metres per metre of altitude (camera motion, pose noise)
  min_shift_m: 0.5      # never stricter than this
  area_frac: 0.35       # allowed relative area change |A1 - A2| / max(A1, A2)
  ego_motion: true      # subtract the median ground shift of all tracked regions (the camera's own motion)
  skip_clipped: true    # regions cut by the image border change shape with the view: no jitter test for them

features:               # normalisation of Eq. 2's features b_k(v) to [0, 1]
  area_ref_m2: 200.0    # area: min(1, A / area_ref)
  clearance_ref_m: 20.0 # clearance: min(1, r / clearance_ref), r = clear disk radius at the touchdown point
                        # (20 m: the safe mission keeps paying for margin well past the 2 m disk, which is
                        # what survives a hazard the segmenter missed)
  distance_ref_m: 15.0  # centre / rescue: exp(-d / distance_ref)
  manoeuvre_ref_m: 30.0 # manoeuvre: exp(-d / manoeuvre_ref), d = ground distance from the nadir point

hazard:
  # localised: a hazard proof from one of `proximity_rules` that names the neighbour it is about
  # (through one of `proximity_relations`, e.g. near_to(x, y)) is checked by the ranker at pixel
  # level instead (the touchdown disk keeps min_clearance_m from y, plus moving_margin_m when y
  # moves); proofs of `geometric_rules` ask "is there room to land?", which the touchdown-disk
  # test answers by measurement. The gate uses the probability of the remaining proofs.
  # region: the gate uses the reasoner's P(hazard) as it is (seed paper Eq. 1 verbatim).
  scope: localised
  proximity_rules: [r_hazard_near_person, r_hazard_near_obstacle, r_hazard_near_wall,
                    r_hazard_near_vehicle, r_hazard_near_water, r_hazard_moving]
  proximity_relations: [near_to, contain]
  geometric_rules: [r_hazard_small, r_hazard_irregular]
  moving_margin_m: 1.0
  # Pixels of these classes in any window frame, carried into the newest frame by the camera's motion,
  # are kept off like the newest frame's: a person the segmenter sees in 2 frames of 5 is still there.
  # Only the small things a segmenter flickers on: large hazards do not flicker, and remembering them
  # only erodes their borders by misregistration (docs/RESULTS.md#what-changed-in-the-third-session).
  memory_classes: [person, dog, car, bicycle, obstacle, fence]

clearance:
  border_is_boundary: true  # the ground beyond the image edge is unknown: treat the edge as a hazard
  across_regions: true      # the disk may reach into neighbours that passed the gate too (PSSG tiles of one
                            # surface); false: every region boundary is an obstacle

proposal:
  validity_s: 1.0       # valid_until_ns = capture stamp + validity
  max_candidates: 10    # candidates listed in the proposal (best first)
  switch_margin: 0.05   # keep the previous choice while its score is within this of the best
  touchdown_tolerance_m: 0.25  # points this close to the best clearance count as best: the nearest to the
                               # mission's reference (nadir, centre, target, last frame's point) wins
  hold_site: true       # once the window is full, the chosen point is fixed on the ground and kept while the
                        # surface under it passes and the disk fits there (a descending vehicle does not chase it)
  hold_margin: null     # a number: also give it up when another site scores more than this above it
  hold_shift_m: 1.0     # the held point may move this far on its surface to keep the disk clear
  hold_unseen_s: 5.0    # out of view (a vehicle tilting towards it) it is still proposed this long: about
                        # the time to cross half the view at 35 m and 5 m/s
  divert_m: 5.0         # once a held point is given up, the next site is the passing point nearest it
                        # within this (null: the best-scoring site anywhere): a landing diverts little

default_mission: safe

# Per mission: gate thresholds and the weights w_k of Eq. 2 (normalised to sum 1 when used).
# Weight keys: area, clearance, safety, centre, rescue, manoeuvre.
missions:
  safe:                 # maximise the margin: clear first, then certainly safe
    hazard_threshold: 0.3   # P(hazard) >= this in any window frame rejects the region
    min_safe: 0.5           # P(safe) below this in the current frame rejects the region
    min_landable: 0.5       # P(landable) below this in the current frame rejects the region
    min_clearance_m: 2.0    # the touchdown disk must fit (the safe zone's 2.0 m: docs/DESIGN.md#safe-zone)
    clearance_cap_m: null   # touchdown: maximise clearance (null = no cap)
    # Clearance first: with a weak segmenter the margin is what survives a missed hazard (tuned on
    # val, not sil: docs/RESULTS.md#what-changed-in-the-second-session).
    weights: {area: 0.10, clearance: 0.60, safety: 0.25, centre: 0.0, rescue: 0.0, manoeuvre: 0.05}
  emergency:            # land soon and near the mission centre; slightly looser gate
    hazard_threshold: 0.45
    min_safe: 0.4
    min_landable: 0.5
    min_clearance_m: 2.0
    clearance_cap_m: 3.0    # touchdown: clearance up to this is maximised, then nearest the centre
    weights: {area: 0.05, clearance: 0.15, safety: 0.20, centre: 0.45, rescue: 0.0, manoeuvre: 0.15}
  rescue:               # land near the rescue target but never on its footprint
    hazard_threshold: 0.4
    min_safe: 0.4
    min_landable: 0.5
    min_clearance_m: 2.0
    clearance_cap_m: 3.0    # touchdown: clearance up to this is maximised, then nearest the target
    target_radius_m: 2.0    # footprint: disk around the target (plus the target's own region if a hazard)
    standoff_m: 1.0         # and this margin around the footprint is kept free too
    weights: {area: 0.05, clearance: 0.15, safety: 0.20, centre: 0.0, rescue: 0.50, manoeuvre: 0.10}
