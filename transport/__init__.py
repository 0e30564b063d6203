"""Transport: messages and their codec, key expressions, zenoh sessions, the node of a
process, its inbox and fixed-rate loop, the impairment channels and delay lines, a network
in virtual time, recordings and the generated access control.

Knows nothing of the control law or of scenario files: ``controller`` and ``plant_sim``
never import this package, and it imports neither (docs/architecture.md).
"""
