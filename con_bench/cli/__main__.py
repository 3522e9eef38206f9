"""``python -m con_bench.cli``: the same as the ``con-bench`` command."""

import sys

from con_bench.cli import main

sys.exit(main())
