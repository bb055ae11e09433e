"""Image-based rendering from z-buffered cube maps (Darsa, Costa Silva, Varshney 1997).

`ibr` never imports a renderer: it consumes cube maps with depth from EXR files or arrays.
The entry points: `read_node` nodes, `triangulate` them, make a `Synthesizer` on the GL context
(`get_context`) and `Synthesizer.render` a `Camera`'s view with a strategy (`strategy_names`; add
your own with `register_strategy` or `load_plugin`), or several strategies from one rasterization
(`Synthesizer.render_many`, `Synthesizer.render_frame`); `to_display` and `save_png` turn its colour into
a PNG.
"""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "Camera": "camera:Camera", "FrameViews": "merge:FrameViews", "MergeOptions": "options:MergeOptions",
    "Node": "node:Node", "Strategy": "strategies:Strategy", "Synthesizer": "merge:Synthesizer", "View": "merge:View",
    "WeightParams": "options:WeightParams", "get_context": "gl:get_context", "get_strategy": "strategies:get",
    "load_plugin": "strategies:load_plugin", "read_node": "node:read_node", "register_strategy": "strategies:register",
    "save_png": "display:save_png", "strategy_names": "strategies:names", "to_display": "display:to_display",
    "tol": "tolerances:tol", "triangulate": "triangulation:triangulate", "write_node": "node:write_node",
})
