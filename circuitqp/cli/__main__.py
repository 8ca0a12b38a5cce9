"""``python -m circuitqp.cli ...`` = ``circuitqp ...``."""
import sys

from circuitqp.cli import main

sys.exit(main())
