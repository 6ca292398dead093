"""``python -m stlgen``: the command line (see :mod:`stlgen.cli`)."""
from .cli import main

main()
