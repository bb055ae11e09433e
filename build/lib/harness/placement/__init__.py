"""Stage 6, the node placement for a path: candidates near it and a cost model from depth-only Mitsuba casts
(`build_model`), the greedy selection with refinement and its tear and PSNR targets (`place`, `place_for`,
`place_for_psnr`), and the placed scene's TOML (`write_placed`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "AUTO_MAX_NODES": "select:AUTO_MAX_NODES", "AUTO_MAX_TEARS": "select:AUTO_MAX_TEARS",
    "CostModel": "candidates:CostModel", "Goal": "select:Goal", "MAX_PLACED": "select:MAX_PLACED",
    "Placement": "select:Placement", "PlacementSettings": "candidates:PlacementSettings",
    "arc_positions": "candidates:arc_positions", "auto_place": "select:auto_place",
    "build_model": "candidates:build_model", "describe_placement": "select:describe_placement",
    "load_for_placement": "scene_toml:load_for_placement", "place": "select:place", "place_for": "select:place_for",
    "place_for_psnr": "select:place_for_psnr", "predict": "select:predict", "write_placed": "scene_toml:write_placed",
})
