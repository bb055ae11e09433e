"""Image-based rendering from z-buffered cube maps (Darsa, Costa Silva, Varshney 1997).

`ibr` never imports a renderer: it consumes cube maps with depth from EXR files or arrays.
"""
from ibr.camera import Camera
from ibr.node import Node, read_node, write_node
from ibr.tol import tol

__all__ = ["Camera", "Node", "read_node", "write_node", "tol"]
