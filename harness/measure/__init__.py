"""Stage 7, the measurements: run time against error and the paper's frame rates (`run_bench`, drawn by
`write_bench`), the accuracy levers' whole runs (`measure_levers`), how a run's cost grows (`run_scaling`, drawn by
`write_scaling`), node-centre frames against a plain lookup (`measure_node_centres`), the reprojection's floor
against a plain draw (`measure_floor`), and the numerical stress cases (`harness.measure.stress`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "FloorTiming": "raster_floor:FloorTiming", "TARGETS": "bench:TARGETS", "bench_document": "bench:bench_document",
    "measure_floor": "raster_floor:measure_floor", "run_bench": "bench:run_bench",
    "write_bench": "bench_report:write_bench", "LEVERS": "levers:LEVERS", "LeverPoint": "levers:LeverPoint",
    "measure_levers": "levers:measure_levers", "run_scaling": "scaling:run_scaling",
    "write_scaling": "bench_report:write_scaling", "measure_node_centres": "node_centre:measure_node_centres",
})
