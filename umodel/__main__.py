"""``python -m umodel`` is the ``umodel`` command."""

import sys

from .cli.main import main

sys.exit(main())
