"""Stage 3, the scores: PSNR, SSIM, FLIP and tear coverage on display-referred images (`harness.score.metrics`),
MPEG's IV-PSNR (`iv_psnr`), each frame's regions from geometry (`classify`), and means with confidence intervals
and paired comparisons that respect the frames' serial dependence (`mean_ci`, `serial_dependence`, `paired`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "CACHE_CHANNELS": "regions:CACHE_CHANNELS", "cache_parts": "regions:cache_parts",
    "channels_defect": "regions:channels_defect", "CLASSES": "regions:CLASSES", "classify": "regions:classify",
    "code_sums": "regions:code_sums", "CODES": "regions:CODES", "Comparison": "stats:Comparison",
    "decide": "stats:decide", "Dependence": "stats:Dependence", "display_floats": "metrics:display_floats",
    "EQUIVALENCE_DB": "stats:EQUIVALENCE_DB", "Estimate": "stats:Estimate", "iv_psnr": "ivpsnr:iv_psnr",
    "from_channels": "regions:from_channels", "mean_ci": "stats:mean_ci",
    "MIN_EFFECTIVE_FRAMES": "stats:MIN_EFFECTIVE_FRAMES", "paired": "stats:paired", "psnr": "metrics:psnr",
    "REGION_OF_CODE": "regions:REGION_OF_CODE", "REGIONS": "regions:REGIONS", "Regions": "regions:Regions",
    "score_maps_reusing": "metrics:score_maps_reusing", "serial_dependence": "stats:serial_dependence",
    "SPLIT": "regions:SPLIT", "ssim": "metrics:ssim", "to_channels": "regions:to_channels",
    "UNBOUNDED": "stats:UNBOUNDED", "Value": "metrics:Value", "VIEW_DEPENDENT": "regions:VIEW_DEPENDENT",
})
