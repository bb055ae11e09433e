"""``ibr-harness scenes``: describe every built-in scene."""
from __future__ import annotations

import argparse

from harness.cli import options
from harness.scene.builtin import describe_scene
from harness.scene.spec import builtin_names, load_scene


def add_arguments(p: argparse.ArgumentParser) -> None:
    """It takes no options of its own."""


def run(args: argparse.Namespace) -> int:
    """Describe every built-in scene."""
    options.start(args)
    for name in builtin_names():
        print(describe_scene(load_scene(name)))
    return 0
