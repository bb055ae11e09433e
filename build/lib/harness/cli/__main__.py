"""``python -m harness.cli``: the same as ``ibr-harness``."""
import sys

from harness.cli import main

sys.exit(main())
