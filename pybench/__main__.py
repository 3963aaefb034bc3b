"""``python -m pybench``: the bench's single command line."""

import sys

from pybench.cli import main

sys.exit(main())
