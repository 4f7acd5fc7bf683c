"""``python -m swarm.bench MISSION RUN_DIR``: one solver path's closed loop in a fresh interpreter
(``swarm.bench.measure.own_process_path``)."""

import sys

from swarm.bench.measure import own_process_main

sys.exit(own_process_main(sys.argv[1:]))
