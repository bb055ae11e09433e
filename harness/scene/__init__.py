"""Stage 1, the scene: scene TOML files read strictly (`SceneSpec`, its nodes and camera paths), what the Mitsuba
scene loads (`scene_files`, its content hash; `check_meshes`, its meshes' face indices), and the built-in scenes'
generator."""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "BUILTIN_SCENES": "builtin:BUILTIN_SCENES", "Key": "spec:Key", "PathSpec": "spec:PathSpec",
    "RENDER_CHECKS": "spec:RENDER_CHECKS", "RenderSettings": "spec:RenderSettings", "SCENES_DIR": "spec:SCENES_DIR",
    "SceneFiles": "files:SceneFiles", "SceneSpec": "spec:SceneSpec", "builtin_names": "spec:builtin_names",
    "check_keys": "spec:check_keys", "check_meshes": "meshes:check_meshes", "content_hash": "files:content_hash",
    "describe_scene": "builtin:describe_scene",
    "load_error_summary": "files:load_error_summary", "load_scene": "spec:load_scene",
    "parse_scene": "spec:parse_scene", "plain_name": "spec:plain_name", "read_toml": "spec:read_toml",
    "scene_files": "files:scene_files", "toml_table": "spec:toml_table", "toml_tables": "spec:toml_tables",
    "toml_vec3": "spec:toml_vec3", "warn_float32_precision": "files:warn_float32_precision",
    "with_settings": "spec:with_settings", "write_scenes": "builtin:write_scenes",
})
