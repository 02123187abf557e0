"""`python -m studio.bench` (`make bench`): the GA table, the CLI's start-up, the runtime's table, then which model
fits your robot."""

from __future__ import annotations

import importlib
import importlib.util
import sys


def main() -> int:
    from studio.bench import ga

    ga.main()
    print()
    from studio.bench import startup

    startup.main([])
    rc = 0
    for name in ("studio.bench.runtime", "studio.bench.models"):  # models: "which model fits your robot"
        if importlib.util.find_spec(name) is not None:
            print()
            rc = rc or int(importlib.import_module(name).main([]) or 0)
    return rc


if __name__ == "__main__":
    sys.exit(main())
