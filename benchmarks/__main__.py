"""``python -m benchmarks``: see ``benchmarks/run.py`` (a module, so worker processes can
import the functions they run)."""

import sys

from benchmarks.run import main

sys.exit(main())
