"""`python -m app` is the `wrinkles` console script."""

import sys

from app.cli import main

sys.exit(main())
