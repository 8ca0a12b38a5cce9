"""``python -m circuitqp.cli ...`` = ``circuitqp ...``."""
import sys

from circuitqp.cli import main

if __name__ == "__main__":      # dask's spawned workers re-import the main module: no second CLI run there
    sys.exit(main())
