import sys

from vehicle_sim.node import main

sys.exit(main())
