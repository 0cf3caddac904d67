import sys

from weldcell.cli import main

sys.exit(main())
