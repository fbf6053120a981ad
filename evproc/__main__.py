"""``python -m evproc``: the same CLI as the ``evproc`` console script."""

import sys

from evproc.cli.main import main

sys.exit(main())
