"""`python -m studio.bench` (`make bench`): the GA table, then the runtime's table when that module exists."""

from __future__ import annotations

import importlib
import importlib.util
import sys


def main() -> int:
    from studio.bench import ga

    ga.main()
    if importlib.util.find_spec("studio.bench.runtime") is not None:
        print()
        return int(importlib.import_module("studio.bench.runtime").main() or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
