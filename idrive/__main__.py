"""``python -m idrive``: the same entry point as the ``idrive`` script, for a venv without its bin on PATH."""

import sys

from idrive.cli import main

sys.exit(main())
