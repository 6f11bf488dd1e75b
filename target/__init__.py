"""The virtual target: Omega*(t) broadcast over Zenoh (``cgvf-target``)."""
