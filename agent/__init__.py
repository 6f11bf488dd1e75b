"""One robot of the swarm as its own OS process (``cgvf-agent``)."""
