"""Closed loops in virtual time: the in-process runner, the impaired virtual network (a fast
path and a message-by-message reference) and the straightforward baseline."""
