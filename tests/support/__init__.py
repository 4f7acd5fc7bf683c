"""Helpers shared by several test modules (no test module imports another).

- ``repo``: where the repository and its mission files are, and how to run its CLI;
- ``missions``: the paper mission as data, mission files written for a test, small chains;
- ``ocp``: fixed OCP instances and the baseline's plan of them, for the solver paths' tests;
- ``closed_loop``: one vehicle flown head-on at an obstacle;
- ``runs``: what a finished run leaves (its state columns, its recording and its replay);
- ``bus``: a Zenoh router on loopback.
"""
