"""The control law: graph, observers and protocols. Pure: no I/O, no clock, no transport."""

from .graph import Graph, GraphError
from .leader_velocity import LeaderVelocityEstimator
from .observers import FiniteTimeESO, SlidingModeDO, Smeso
from .params import EsoParams, LeaderVelocityParams, Lemma2Warning, ProtocolParams, SmdobParams
from .protocols import (
    NoObserverProtocol,
    Protocol,
    Theorem7Protocol,
    Theorem11Protocol,
    crossed,
    crossing,
    make_protocol,
)
from .state import StateError

__all__ = [
    "EsoParams",
    "FiniteTimeESO",
    "Graph",
    "GraphError",
    "LeaderVelocityEstimator",
    "LeaderVelocityParams",
    "Lemma2Warning",
    "NoObserverProtocol",
    "Protocol",
    "ProtocolParams",
    "SlidingModeDO",
    "Smeso",
    "SmdobParams",
    "StateError",
    "Theorem7Protocol",
    "Theorem11Protocol",
    "crossed",
    "crossing",
    "make_protocol",
]
