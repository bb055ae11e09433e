"""Stage 6, the measurements: run time against error and the paper's frame rates (`run_bench`, drawn by
`write_bench`), the reprojection's floor against a plain draw (`measure_floor`), and the numerical stress
cases (`harness.measure.stress`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "FloorTiming": "raster_floor:FloorTiming", "TARGETS": "bench:TARGETS", "bench_document": "bench:bench_document",
    "measure_floor": "raster_floor:measure_floor", "run_bench": "bench:run_bench",
    "write_bench": "bench_report:write_bench",
})
