"""Per-site levels by name prefix (`snn.site_levels` of a model JSON), over the firing sites of a
safetensors file (its `snn.threshold.<site>` tensors). No dependencies: the header is read as it is
(an 8-byte little-endian length, then JSON)."""
import json

PREFIX = "snn.threshold."


def firing_sites(weights):
    """The firing sites of a safetensors file, sorted."""
    with open(weights, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(n))
    return sorted(k[len(PREFIX):] for k in header if k.startswith(PREFIX))


def by_prefix(sites, levels):
    """`{site: L}` for every site whose name starts with a prefix of `levels` (`{prefix: L}`; a later
    prefix wins where two match). Raises ValueError naming a prefix that matches no site."""
    missing = [p for p in levels if not any(s.startswith(p) for s in sites)]
    if missing:
        raise ValueError(f"no firing site starts with {', '.join(map(repr, missing))}")
    return {s: lv for s in sites for p, lv in levels.items() if s.startswith(p)}
