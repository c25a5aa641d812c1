"""Evaluate a benchmark suite (thin wrapper over ``jaxloc eval --suite``).

    python eval/run_suite.py eval/suites/synthetic_rain.yaml --out runs/synthetic_rain [--ray auto]
"""

import sys

from jaxloc.cli.main import main

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1].startswith("-"):
        sys.exit("usage: python eval/run_suite.py SUITE.yaml --out DIR [jaxloc eval options]")
    sys.exit(main(["eval", "--suite", sys.argv[1], *sys.argv[2:]]))
