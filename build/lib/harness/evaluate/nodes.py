"""What the report shows of each node: its triangles' quality seen from its centre, its colour, and the
wireframe of its busiest face (`NodeSummary`).
"""
from __future__ import annotations

import numpy as np

from harness.evaluate.results import FaceWireframe, NodeSummary
from harness.score import metrics
from ibr.cubemap import AXIS, RIGHT, UP, face_camera, unfold
from ibr.merge import Synthesizer
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.glsl import COVERAGE_REAL


def node_summary(k: int, node: Node, mesh: Mesh, syn: Synthesizer) -> NodeSummary:
    """Triangle quality seen from the node centre, face by face (paper Figure 11)."""
    quality = np.full((6, node.size, node.size), np.nan)
    for f in range(6):
        if node.faces[f]:
            v = syn.render_node(k, face_camera(node.center, f, node.size))
            quality[f] = np.where(v.coverage == COVERAGE_REAL, v.quality, np.nan)
    color = np.stack([metrics.display_floats(node.color[f]) for f in range(6)])
    st = mesh.stats
    return NodeSummary(index=k, center=tuple(float(x) for x in node.center), triangles=st.triangles,
                       tear_triangles=st.tear_triangles, error_px_max=float(st.measured_max),
                       faces=tuple(bool(f) for f in node.faces), wireframe=face_wireframe(mesh, node.size),
                       seconds=float(st.seconds), quality_image=unfold(quality),
                       color_image=np.nan_to_num(unfold(color)))


def face_wireframe(mesh: Mesh, size: int) -> FaceWireframe | None:
    """The triangles of the face of ``mesh`` that has the most, on that face's ``size`` x ``size`` samples;
    None for an empty mesh.

    A vertex lies at ``Z * d`` from the centre with ``d`` its sample direction (major component 1 along
    the face's axis), so its face coordinates are ``d``'s projection onto the face's right and up vectors.
    """
    counts = np.diff(mesh.face_offsets)
    if not counts.any():
        return None
    f = int(np.argmax(counts))
    tris = mesh.triangles[mesh.face_offsets[f]:mesh.face_offsets[f + 1]]
    used, local = np.unique(tris, return_inverse=True)
    v = mesh.vertices[used].astype(np.float64)
    depth = v @ AXIS[f]
    u, w = v @ RIGHT[f] / depth, -(v @ UP[f]) / depth
    points = np.stack([(u + 1.0) / 2.0, (w + 1.0) / 2.0], axis=1) * (size - 1)
    return FaceWireframe(face=f, points=points.astype(np.float32), triangles=local.reshape(-1, 3).astype(np.int32),
                         tear=mesh.tear[mesh.face_offsets[f]:mesh.face_offsets[f + 1]].copy())
