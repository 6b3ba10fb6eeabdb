"""``python -m hpc_mca`` is the same as the ``hpc-mca`` command."""
import sys

from hpc_mca.cli.main import main

sys.exit(main())
