"""Experiments: one script per paper figure or table, and the comparison bench.

Each script has ``main(argv=None)``, a ``--quick`` smoke mode and writes JSON and PNG
files under a results folder (``results/`` by default, not committed).
"""
