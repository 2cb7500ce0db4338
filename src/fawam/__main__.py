"""`python -m fawam ...` is the `fawam` command (e.g. under `accelerate launch -m fawam train ...`)."""

import sys

from fawam.cli import main

sys.exit(main())
