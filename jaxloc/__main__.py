import sys

from jaxloc.cli.main import main

sys.exit(main())
