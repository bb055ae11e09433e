"""Stage 5, the outputs: the output folder a run writes into (`OutputDir`), the checks before any work
(`harness.outputs.preflight`), metrics.json and frames.csv (`harness.outputs.store`), the per-frame images
(`ImageWriter`), the report (`write_report`) and the regression gate (`harness.outputs.gate`), with a baseline's
stored frames (`FrameStore`, `compare_frames`) and its diff report (`write_check_report`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "DASH": "html:DASH", "ENV": "html:ENV", "ENVIRONMENT_ERRNOS": "folders:ENVIRONMENT_ERRNOS",
    "ImageWriter": "images:ImageWriter", "OutputDir": "folders:OutputDir", "REGION_COLOURS": "images:REGION_COLOURS",
    "Tolerances": "gate:Tolerances", "Verdict": "gate:Verdict", "check_file": "folders:check_file",
    "check_folder": "folders:check_folder", "check_identity": "gate:check_identity",
    "check_strategies": "gate:check_strategies", "compare": "gate:compare", "default_out": "folders:default_out",
    "figure_uri": "html:figure_uri", "findings_table": "gate:findings_table", "frames_csv": "store:frames_csv",
    "load_baseline": "gate:load_baseline", "num": "html:num", "place_labels": "html:place_labels",
    "read_json": "store:read_json", "region_image": "images:region_image",
    "save_display_png": "images:save_display_png", "to_document": "store:to_document",
    "write_json": "store:write_json", "write_report": "report:write_report", "write_verdict": "gate:write_verdict",
    "FrameStore": "gate_frames:FrameStore", "FrameCollector": "gate_frames:FrameCollector",
    "compare_frames": "gate_frames:compare_frames", "read_store": "gate_frames:read_store",
    "write_check_report": "check_report:write_check_report",
})
