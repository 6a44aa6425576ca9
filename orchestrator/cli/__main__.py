"""`python -m orchestrator.cli`: the `fleet` command."""

import sys

from orchestrator.cli import main

sys.exit(main())
