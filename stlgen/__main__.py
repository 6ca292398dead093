"""``python -m stlgen``: the command line (see :mod:`stlgen.cli`)."""
from stlgen.cli import main

main()
