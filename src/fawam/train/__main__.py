"""`python -m fawam.train ...` = `fawam train ...` (what `accelerate launch -m fawam.train` runs)."""

import sys

from fawam.train.cli_args import main

sys.exit(main())
