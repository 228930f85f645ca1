"""``python -m quadjax.cli``: the ``quadjax`` command."""

import sys

from quadjax.cli import main

sys.exit(main())
