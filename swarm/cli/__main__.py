"""``python -m swarm.cli``: the command line, as the ``swarm`` console command runs it."""

from swarm.cli import main

main()
