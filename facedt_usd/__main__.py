"""``python -m facedt_usd`` runs the console script."""

import sys

from facedt_usd.cli import main

sys.exit(main())
