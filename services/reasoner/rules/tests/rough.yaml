name: rough
description: >
  Cracked, broken paving (not smooth in the image) fires r_hazard_rough; a sloped lawn or the flank
  of a heap (not flat: the relief cue) fires r_hazard_slope, and each only its own.
regions:
  - id: 1
    class: paved_area
    area_m2: 100
    attributes: {is_smooth_surface: 0.15}
  - id: 2
    class: grass
    area_m2: 100
    attributes: {is_flat_surface: 0.1}
expect:
  - region: 1
    hazard: ">= 0.8"
    fires: [r_hazard_rough]
    not_fires: [r_hazard_slope]
  - region: 2
    hazard: ">= 0.85"
    fires: [r_hazard_slope]
    not_fires: [r_hazard_unstable, r_hazard_rough]
