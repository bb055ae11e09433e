"""What the self-contained HTML reports share: the jinja environment and page, CSS, numbers, pictures.

Both report.html of a run (`harness.report`) and bench.html (`harness.bench_report`) extend the page
``page.html`` of `ENV`: it holds the document head and the CSS they share; a report fills the
blocks ``title``, ``style`` (its own CSS) and ``body``. Pictures are embedded as base64 PNG data URIs,
so a report needs no other file, network or script.
"""
from __future__ import annotations

import base64
import io
import math

import jinja2
from matplotlib.figure import Figure

DASH = "\u2014"
"""What an undefined number shows as."""

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{% block title %}{% endblock %}</title>
<style>
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", "DejaVu Sans", sans-serif; color: #222;
       margin: 0 auto; max-width: 1320px; padding: 1.2em 1.6em 4em; background: #fcfcfb; }
h1 { font-size: 1.7em; margin: 0.2em 0 0.1em; }
h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 2px solid #e4e4e0; padding-bottom: 0.2em; }
h3 { font-size: 1.05em; margin: 1.2em 0 0.4em; }
table { border-collapse: collapse; margin: 0.6em 0; font-variant-numeric: tabular-nums; }
th, td { padding: 0.28em 0.65em; border-bottom: 1px solid #e4e4e0; text-align: right; vertical-align: top; }
th { background: #f1f1ee; font-weight: 600; }
{% block style %}{% endblock %}
</style>
</head>
<body>
{% block body %}{% endblock %}
</body>
</html>
"""
"""The page every report extends; its CSS is the page, heading and table style of every report."""

ENV = jinja2.Environment(loader=jinja2.DictLoader({"page.html": _PAGE}), autoescape=True,
                         undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
"""The one jinja environment of the reports (escaping on, an undefined name is an error); report
templates are built with ``ENV.from_string``, start with ``{% extends "page.html" %}`` and may call
`num`."""


def num(x: float | None, digits: int, *, scale: float = 1.0) -> str:
    """``x * scale`` with ``digits`` decimals; `DASH` where ``x`` is None or not finite."""
    return DASH if x is None or not math.isfinite(x) else f"{x * scale:.{digits}f}"


ENV.globals["num"] = num


def figure_uri(fig: Figure) -> str:
    """A matplotlib figure as a PNG data URI (for self-contained HTML)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return png_data_uri(buf.getvalue())


def png_data_uri(png: bytes) -> str:
    """PNG bytes as a ``data:image/png;base64,...`` URI."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def signed(x: float | None, digits: int, *, scale: float = 1.0) -> str:
    """``x * scale`` with an explicit sign and ``digits`` decimals (a difference); `DASH` where undefined."""
    return DASH if x is None or not math.isfinite(x) else f"{x * scale:+.{digits}f}"


def percent(x: float | None, digits: int = 1) -> str:
    """A fraction in [0, 1] as a percentage with ``digits`` decimals and " %"; `DASH` where undefined."""
    return DASH if x is None or not math.isfinite(x) else f"{100.0 * x:.{digits}f} %"


ENV.globals["signed"] = signed
ENV.globals["percent"] = percent
