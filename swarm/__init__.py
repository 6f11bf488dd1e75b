"""What the swarm's processes share: wire messages and key expressions, the link model, the
scenario file, run directories, the swarm clock, Zenoh session settings, process helpers and ids.

Nothing is imported here, so ``import swarm.scenario`` does not pull in zenoh.
"""
