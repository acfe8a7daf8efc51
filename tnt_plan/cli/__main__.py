"""``python -m tnt_plan.cli``, as ``tnt-plan``."""

import sys

from tnt_plan.cli import main

sys.exit(main())
