"""What a Mitsuba scene's own camera says about the scene: its up axis (`sensor_up`).

Most Mitsuba and Blender scenes are Z-up, the built-ins Y-up. A path whose keys give no ``up`` takes
the scene's: ``[scene] up`` in the scene TOML, else the first sensor's ``to_world``, else +Y. Read from
the XML alone (no Mitsuba): a ``<lookat up="..."/>`` or a ``<matrix value="..."/>`` (its second column,
the camera's local +Y), when that is the sensor transform's only step; anything else tells nothing.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ibr.files import XML_LIMIT, read_regular

UP_WARN_DEG = 45.0
"""A path key whose camera is rolled farther than this from the scene's up is warned about (`UpAxisWarning`)."""
LEVEL_MIN = 0.1
"""Below this length of the scene's up across the view (a view within about 6 degrees of straight up or down)
a camera has no roll to speak of: any up is as upright as another."""


class UpAxisWarning(UserWarning):
    """A path's up is far from the scene's: its frames are rolled or upside down."""


def _numbers(text: str | None, count: int) -> np.ndarray | None:
    """``count`` finite floats from Mitsuba's comma- or space-separated text, or None."""
    try:
        v = np.array([float(x) for x in (text or "").replace(",", " ").split()], dtype=np.float64)
    except ValueError:  # a $variable or other text: nothing known
        return None
    return v if v.size == count and np.all(np.isfinite(v)) else None


def _transform_up(transform: ET.Element) -> np.ndarray | None:
    steps = list(transform)
    if len(steps) != 1:
        return None
    step = steps[0]
    if step.tag == "lookat":
        return _numbers(step.get("up"), 3)
    if step.tag == "matrix":
        m = _numbers(step.get("value"), 16)
        return None if m is None else m.reshape(4, 4)[:3, 1]
    return None


def sensor_up(xml: Path) -> tuple[float, float, float] | None:
    """The up axis of the first sensor in the Mitsuba scene ``xml`` (unit length), or None if it has none we can read.

    A scene file that does not parse gives None here: loading it with Mitsuba reports the problem.
    """
    try:
        root = ET.fromstring(read_regular(xml, what="Mitsuba scene", limit=XML_LIMIT))
    except ET.ParseError:
        return None
    sensor = root.find("sensor")
    transform = None if sensor is None else sensor.find("transform[@name='to_world']")
    up = None if transform is None else _transform_up(transform)
    if up is None or not np.linalg.norm(up) > 0:
        return None
    u = up / np.linalg.norm(up)
    return (float(u[0]), float(u[1]), float(u[2]))


def roll_deg(forward, up, scene_up) -> float | None:
    """How far a camera looking along ``forward`` with ``up`` is rolled from upright in a scene whose up is
    ``scene_up``: the angle between the two ups across the view, degrees; None where the view is (near) the
    scene's up or down."""
    f = np.asarray(forward, dtype=np.float64) / np.linalg.norm(forward)
    across = lambda v: np.asarray(v, dtype=np.float64) - np.dot(v, f) * f
    s, u = across(scene_up), across(up)
    if np.linalg.norm(s) < LEVEL_MIN * np.linalg.norm(scene_up) or not np.linalg.norm(u) > 0:
        return None
    c = float(np.dot(s, u) / (np.linalg.norm(s) * np.linalg.norm(u)))
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))
