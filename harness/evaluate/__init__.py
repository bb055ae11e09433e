"""Stage 4, the evaluation: a run of every strategy along a path against ground truth (`evaluate`, configured
by `RunConfig`), the scoring of its frames in worker processes (`harness.evaluate.scoring`), their aggregation,
and the records a run produces (`RunResult` and the rest of `harness.evaluate.results`); an imported method's
images (`find_images`) and the ``--quality`` presets (`QUALITIES`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "Budget": "results:Budget", "Diagnostic": "results:Diagnostic", "NoiseCorrected": "results:NoiseCorrected",
    "diagnose": "diagnostics:diagnose", "frame_magnification": "diagnostics:frame_magnification", "BudgetShare": "results:BudgetShare", "ERROR_SPACES": "config:ERROR_SPACES",
    "FaceWireframe": "results:FaceWireframe", "FrameScore": "results:FrameScore",
    "FrameSynthesis": "scoring:FrameSynthesis", "FrameWriter": "config:FrameWriter", "Handoff": "handoff:Handoff",
    "NodeSummary": "results:NodeSummary", "NoiseFloor": "results:NoiseFloor",
    "PixelComparison": "results:PixelComparison", "Provenance": "results:Provenance", "REFERENCE": "config:REFERENCE",
    "REFERENCE_STRATEGY": "config:REFERENCE_STRATEGY", "RegionResult": "results:RegionResult",
    "RegionScore": "results:RegionScore", "RunConfig": "config:RunConfig", "RunResult": "results:RunResult",
    "ScoreJob": "scoring:ScoreJob", "ScoredFrame": "scoring:ScoredFrame", "SecondNode": "results:SecondNode",
    "SharedArrays": "handoff:SharedArrays", "StrategyImages": "results:StrategyImages",
    "StrategyResult": "results:StrategyResult", "Strip": "results:Strip", "evaluate": "run:evaluate",
    "face_wireframe": "nodes:face_wireframe", "frame_nodes": "scoring:frame_nodes",
    "node_error_bounds": "error_bounds:node_error_bounds", "score_frame": "scoring:score_frame",
    "score_job": "scoring:score_job", "triangulation_label": "config:triangulation_label",
    "MethodImages": "methods:MethodImages", "find_images": "methods:find_images", "read_display": "methods:read_display",
    "Quality": "config:Quality", "QUALITIES": "config:QUALITIES",
})
