"""``python -m streamprim`` runs the ``streamprim`` command."""

import sys

from streamprim.cli import main

sys.exit(main())
