import sys

from pyomo_ancf.cli import main

sys.exit(main())
