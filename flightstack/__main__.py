import sys

from flightstack.tools.cli import main

sys.exit(main())
