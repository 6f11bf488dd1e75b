"""The ``cgvf`` command: the researcher's bench around the swarm's processes.

The CLI table (``lab.cli``), the one-machine launcher (``cgvf up``), the Zenoh router (``cgvf router``),
the reference and networked simulators' drivers (``cgvf sim``, ``cgvf sweep``), the report and the
live progress line. Nothing here runs inside a robot: the launcher starts the processes through their
console scripts and never imports them.
"""
