"""Stage 3, the scores: PSNR, SSIM, FLIP and tear coverage on display-referred images (`harness.score.metrics`),
each frame's regions from geometry (`classify`), and means with confidence intervals and paired comparisons
(`mean_ci`, `paired`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "CACHE_CHANNELS": "regions:CACHE_CHANNELS", "CLASSES": "regions:CLASSES", "CODES": "regions:CODES",
    "Comparison": "stats:Comparison", "EQUIVALENCE_DB": "stats:EQUIVALENCE_DB", "Estimate": "stats:Estimate",
    "REGIONS": "regions:REGIONS", "Regions": "regions:Regions", "SPLIT": "regions:SPLIT",
    "UNBOUNDED": "stats:UNBOUNDED", "Value": "metrics:Value", "cache_parts": "regions:cache_parts",
    "channels_defect": "regions:channels_defect", "classify": "regions:classify", "code_sums": "regions:code_sums",
    "display_floats": "metrics:display_floats", "from_channels": "regions:from_channels",
    "mean_ci": "stats:mean_ci", "paired": "stats:paired", "psnr": "metrics:psnr",
    "score_maps_reusing": "metrics:score_maps_reusing", "ssim": "metrics:ssim", "to_channels": "regions:to_channels",
})
