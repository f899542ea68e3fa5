"""`python -m lifedet`: the same as the `lifedet` command."""
import sys

from lifedet.cli import main

sys.exit(main())
