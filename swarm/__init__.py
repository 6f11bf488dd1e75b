"""What every process of the swarm shares: scenario files, run directories, the report, the
``cgvf`` command, wire messages, the link model, Zenoh sessions, the launcher and the recorder.

Nothing is imported here, so ``import swarm.scenario`` does not pull in zenoh or matplotlib.
"""
