"""`python -m studio.cli ...` (and `torchrun ... -m studio.cli train ...`)."""
import sys

from studio.cli import main

sys.exit(main())
