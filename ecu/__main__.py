import sys

from ecu.node import main

sys.exit(main())
