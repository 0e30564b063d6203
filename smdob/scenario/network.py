"""``[network]``: a seed, a ``default`` channel, per-channel overrides of it, and per-edge
overrides of those (``[network.edge."neighbour:2->1"]``), each a
:class:`transport.impairment.ChannelModel`."""

from __future__ import annotations

from transport.impairment import ChannelModel, GilbertElliott  # the build imports this module only for [network]

from .fields import ScenarioError, number
from .parts import CHANNELS, NetworkPart

CHANNEL_KEYS = {"delay_ms", "jitter_ms", "jitter", "loss", "burst", "duplicate", "reorder"}
BURST_KEYS = {"p", "r", "loss_good", "loss_bad"}


def channel_model(key: str, spec: dict) -> ChannelModel:
    unknown = sorted(set(spec) - CHANNEL_KEYS)
    if unknown:
        raise ScenarioError(f"{key}.{unknown[0]}: unknown key (allowed: {', '.join(sorted(CHANNEL_KEYS))})")
    kwargs = {}
    for name, scale in (("delay_ms", 1e-3), ("jitter_ms", 1e-3)):
        if name in spec:
            kwargs[name.replace("_ms", "_s")] = number(f"{key}.{name}", spec[name]) * scale
    for name in ("jitter", "loss", "duplicate", "reorder"):
        if name in spec:
            kwargs[name] = spec[name]
    burst = spec.get("burst", False)
    try:
        if burst is not False:
            if not isinstance(burst, dict):
                raise ScenarioError(f"{key}.burst: expected false or a table with p, r, loss_good, loss_bad")
            bad = sorted(set(burst) - BURST_KEYS)
            if bad:
                raise ScenarioError(f"{key}.burst.{bad[0]}: unknown key (allowed: {', '.join(sorted(BURST_KEYS))})")
            kwargs["burst"] = GilbertElliott(**burst)
        return ChannelModel(**kwargs)
    except ScenarioError:
        raise
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{key}: {exc}") from None


def network_part(spec: dict, edges: list[str]) -> NetworkPart:
    """Validate ``[network]`` against the run's edge names (see :func:`smdob.wiring.edge_names`)."""
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"network.seed: expected an integer >= 0, got {seed!r}")
    base = spec.get("default", {})
    if not isinstance(base, dict):
        raise ScenarioError("network.default: expected a table")
    channels, raw_channels = {}, {}
    for name in CHANNELS:
        over = spec.get(name, {})
        if not isinstance(over, dict):
            raise ScenarioError(f"network.{name}: expected a table")
        channels[name] = channel_model(f"network.{name}" if name in spec else "network.default", {**base, **over})
        raw_channels[name] = {**base, **over}
    per_edge = spec.get("edge", {})
    if not isinstance(per_edge, dict):
        raise ScenarioError("network.edge: expected a table of edges")
    overrides = {}
    for edge, over in per_edge.items():
        key = f'network.edge."{edge}"'
        if edge not in edges:
            raise ScenarioError(f"{key}: no such edge in this graph (edges: {', '.join(edges)})")
        if not isinstance(over, dict):
            raise ScenarioError(f"{key}: expected a table")
        overrides[edge] = channel_model(key, {**raw_channels[edge.split(":")[0]], **over})
    return NetworkPart(seed=seed, channels=channels, edges=overrides)
