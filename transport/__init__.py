"""Transport: messages, key expressions and zenoh sessions.

Knows nothing of the control law (dependencies point one way: ``controller`` never
imports this package).  The networked processes arrive with issue 3.
"""
