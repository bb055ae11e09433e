"""The report of a real run in headless Chromium: its slider moves and switches strategy, its anchors lead
somewhere, and a screenshot shows the slider's clip (truth left of it, synthesis right)."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from harness.cli import main
from harness.outputs.report import SECTIONS
from tests.harness.browser import CHROMIUM, MISSING, dom_after_scripts, screenshot

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason=MISSING)

STRATEGIES = ("mesh_layering", "soft_z")

# Moves the first slider to 20 %, picks the second strategy, checks every in-page link, follows one.
PROBE = """
window.addEventListener("load", function () {
  var out = {}, box = document.querySelector("div.compare"), over = box.querySelector("div.over");
  var range = box.querySelector("input[type=range]"), select = document.querySelector("select[data-compare]");
  out.box = box.getBoundingClientRect().width;
  out.before = over.getBoundingClientRect().width;
  range.value = "20";
  range.dispatchEvent(new Event("input", {bubbles: true}));
  out.after = over.getBoundingClientRect().width;
  var first = box.querySelector("img.under").src;
  select.selectedIndex = 1;
  select.dispatchEvent(new Event("change", {bubbles: true}));
  var under = box.querySelector("img.under").src;
  out.switched = under !== first && under === document.getElementById(select.value).src;
  out.links = Array.from(document.querySelectorAll('a[href^="#"]')).map(function (a) { return a.getAttribute("href"); });
  out.missing = out.links.filter(function (h) { return !document.getElementById(h.slice(1)); });
  out.target = document.querySelector('nav.toc ol.sub a').getAttribute("href");
  location.hash = out.target;
  setTimeout(function () {
    out.scroll = window.scrollY;
    out.top = document.getElementById(out.target.slice(1)).getBoundingClientRect().top;
    var pre = document.createElement("pre");
    pre.id = "probe";
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  }, 200);
});
"""

# Leaves only the first slider on the page, set to ?v=<percent>, its control hidden: the pixels are the images'.
ISOLATE = """
window.addEventListener("load", function () {
  var box = document.querySelector("div.compare"), range = box.querySelector("input[type=range]");
  document.body.replaceChildren(box);
  document.body.style.margin = document.body.style.padding = box.style.margin = "0";
  range.value = new URLSearchParams(location.search).get("v");
  range.dispatchEvent(new Event("input", {bubbles: true}));
  range.style.visibility = "hidden";
});
"""


def _with_script(html, script: str, name: str):
    """A copy of the report next to it with ``script`` run after its own."""
    page = html.with_name(name)
    page.write_text(html.read_text(encoding="utf-8").replace("</body>", f"<script>{script}</script></body>"),
                    encoding="utf-8")
    return page


@pytest.fixture(scope="module")
def report(tmp_path_factory, mitsuba_variant, render_cache):
    """report.html of a small real run of two strategies."""
    tmp = tmp_path_factory.mktemp("browser")
    rc = main(["-q", "run", "spheres", "--path", "short", "--out", str(tmp / "out"), "--cache-dir", str(render_cache),
               "--strategies", ",".join(STRATEGIES), "--variant", mitsuba_variant, "--face-resolution", "32",
               "--spp", "4", "--workers", "0"])
    assert rc == 0
    return tmp / "out" / "report.html"


@pytest.fixture(scope="module")
def probed(report) -> dict:
    """What `PROBE` found in the report, read back from the DOM after it ran."""
    dom = dom_after_scripts(_with_script(report, PROBE, "probe.html"), report.parent / "profile")
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert found, "the probe script did not finish: " + dom[-500:]
    return json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def test_slider_moves_its_clip_and_switches_strategy(probed):
    # the truth covers half the picture at first, a fifth once the slider is at 20
    assert probed["box"] > 50
    assert probed["before"] == pytest.approx(0.5 * probed["box"], abs=2)
    assert probed["after"] == pytest.approx(0.2 * probed["box"], abs=2)
    assert probed["switched"]


def test_every_anchor_has_a_target_and_following_one_scrolls_to_it(probed):
    links = probed["links"]
    assert probed["missing"] == []
    assert {f"#{key}" for key, _ in SECTIONS} <= set(links)
    assert {h for h in links if h.startswith("#frame-")} and {h for h in links if h.startswith("#node-")}
    assert probed["target"].startswith("#frame-")
    assert probed["scroll"] > 0 and abs(probed["top"]) <= 1  # the frame's heading at the top of the window


def test_screenshot_shows_truth_left_and_synthesis_right_of_the_slider(report, tmp_path):
    page = _with_script(report, ISOLATE, "isolated.html")
    shots = {v: screenshot(page, tmp_path / f"v{v}.png", width=600, height=400, query=f"?v={v}") for v in (0, 50, 100)}
    # the box's width: the columns where the v=0 (all synthesis) and v=100 (all truth) shots differ
    differ = np.nonzero(np.abs(shots[0] - shots[100]).max(axis=(0, 2)) > 0.02)[0]
    assert differ.size > 50, "truth and synthesis look the same: nothing to compare"
    left, right = differ.min(), differ.max()
    half = (left + right) // 2
    rows = slice(0, 300)
    np.testing.assert_allclose(shots[50][rows, left:half - 3], shots[100][rows, left:half - 3], atol=1 / 255)
    np.testing.assert_allclose(shots[50][rows, half + 4:right], shots[0][rows, half + 4:right], atol=1 / 255)
