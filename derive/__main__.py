"""``python -m derive``: write generated/ from the symbolic model."""

import sys
import time

from derive import codegen


def main():
    start = time.perf_counter()
    changed = codegen.write()
    elapsed = time.perf_counter() - start
    status = "changed: " + ", ".join(changed) if changed else "unchanged"
    print(f"generated/ written in {elapsed:.1f} s ({status})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
