"""Image-based rendering from z-buffered cube maps (Darsa, Costa Silva, Varshney 1997).

`ibr` never imports a renderer: it consumes cube maps with depth from EXR files or arrays.
The entry points: `read_node` nodes, `triangulate` them, make a `Synthesizer` on the GL context
(`get_context`) and `Synthesizer.render` a `Camera`'s view with a strategy (`strategy_names`; add
your own with `register_strategy` or `load_plugin`), or several strategies from one rasterization
(`Synthesizer.render_many`, `Synthesizer.render_frame`); `to_display` and `save_png` turn its colour into
a PNG.
"""
from ibr.camera import Camera
from ibr.display import save_png, to_display
from ibr.gl import get_context
from ibr.merge import FrameViews, MergeOptions, Synthesizer, View
from ibr.node import Node, read_node, write_node
from ibr.strategies import Strategy, WeightParams, load_plugin
from ibr.strategies import get as get_strategy
from ibr.strategies import names as strategy_names
from ibr.strategies import register as register_strategy
from ibr.tol import tol
from ibr.triangulate import triangulate

__all__ = ["Camera", "FrameViews", "MergeOptions", "Node", "Strategy", "Synthesizer", "View", "WeightParams", "get_context",
           "get_strategy", "load_plugin", "read_node", "register_strategy", "save_png", "strategy_names",
           "to_display", "tol", "triangulate", "write_node"]
