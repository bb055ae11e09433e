"""Stage 2, the renders: node cube maps and ground-truth frames rendered with Mitsuba 3 (`render_node`,
`render_truth`), each frame's view-dependent shading mask (`render_shading`), the content-addressed cache
they are kept in (`Cache`), triangulated nodes kept there too (`cached_triangulate`), the renders a run needs
(`run_plan`), the Mitsuba variant, and where renders run (in this process or on a Dask cluster,
`harness.render.cluster`)."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "CACHE_ENV": "cache:CACHE_ENV", "Cache": "cache:Cache", "Expect": "cache:Expect", "Frame": "mitsuba:Frame",
    "INSIDE_DIRS": "mitsuba:INSIDE_DIRS", "LOCAL": "cluster:LOCAL", "LoadedScene": "mitsuba:LoadedScene",
    "RenderPlan": "plan:RenderPlan", "SCHEDULER_ENV": "cluster:SCHEDULER_ENV", "back_faces": "mitsuba:back_faces",
    "cache_key": "cache:cache_key", "cached_triangulate": "meshes:cached_triangulate",
    "effective_settings": "mitsuba:effective_settings", "effective_spp": "mitsuba:effective_spp",
    "exported": "cluster:exported", "loaded_scene": "mitsuba:loaded_scene", "needed_faces": "mitsuba:needed_faces",
    "node_digest": "cache:node_digest", "read_frame": "mitsuba:read_frame", "render_node": "mitsuba:render_node",
    "render_shading": "shading:render_shading", "render_truth": "mitsuba:render_truth",
    "resolve_variant": "variant:resolve_variant", "run_plan": "plan:run_plan",
    "scene_hash": "mitsuba:scene_hash", "skipped_names": "mitsuba:skipped_names",
    "start_probes": "variant:start_probes", "truth_slot": "mitsuba:truth_slot",
    "validate_nodes": "mitsuba:validate_nodes", "validate_path": "mitsuba:validate_path",
    "write_frame": "mitsuba:write_frame",
})
