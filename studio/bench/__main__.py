"""`python -m studio.bench` (`make bench`): the GA table, the CLI's start-up, then the runtime's table when that
module exists, then the light runtime (both augmentation orders, ViT-B-32 scoring and torch vs ONNX predict)."""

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
    if importlib.util.find_spec("studio.bench.runtime") is not None:
        print()
        rc = int(importlib.import_module("studio.bench.runtime").main() or 0)
    print()
    from studio.bench import light

    return rc or int(light.main([]) or 0)


if __name__ == "__main__":
    sys.exit(main())
